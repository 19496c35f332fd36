"""Loss ablations of the demo's adaptation: each variant adapts the shipped bird model to the demo
video (``vmr demo``'s video and sizes: 70 frames at 64 px, windows of 20, stride 10, batch 8) with a
fixed number of iterations per window, and prints J (withheld frames), PCK@0.1, the symmetric
Chamfer and the jitter (second difference of the vertices) before -> after as a Markdown table (JSON per variant in OUT).

    python scripts/demo_ablation.py --out /tmp/ablation --variants "default;base_invariance=0;arap=10"

A variant is what :func:`vmr.adapt.config.with_overrides` takes: a comma list of loss weights
(``base_invariance=0`` switches that loss off) and settings such as ``lr=...`` or
``deform_lr_scale=...``; "default" is the shipped settings.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from vmr.adapt.adapt import adapt
from vmr.adapt.config import AdaptConfig, with_overrides
from vmr.adapt.harness import rendered_truth, score_before_after
from vmr.data import RenderedVideo
from vmr.demo import DEMO_IMAGE_SIZE, DemoConfig, render_demo_video, shipped_model_path
from vmr.eval.chamfer import ChamferProtocol
from vmr.io.jsonsafe import json_safe
from vmr.model.predict import load_predictor_model


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--variants", default="default", help="';'-separated variants (see the module docstring)")
    ap.add_argument("--iterations", type=int, default=40, help="iterations per window (default 40)")
    ap.add_argument("--model", default=None, help="model file (default: the shipped models/bird.pt)")
    ap.add_argument("--renderer", default="drjit")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    demo = DemoConfig()  # the demo's video and sizes
    model_path = Path(args.model) if args.model else shipped_model_path()
    video = out / "video"
    if not video.exists():
        render_demo_video(video, demo.frames, DEMO_IMAGE_SIZE, False)
    items, truth = RenderedVideo(video, ground_truth=False), rendered_truth(video)
    protocol = ChamferProtocol(num_points=demo.chamfer_points)
    rows = ["| variant | J before | J after | PCK before | PCK after | Chamfer before | Chamfer after | jitter before | "
            "jitter after | s |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for text in args.variants.split(";"):
        model = load_predictor_model(model_path, "cpu")
        base = AdaptConfig(window_size=demo.window, stride=demo.stride, iterations=args.iterations,
                           batch_size=demo.batch_size, renderer=args.renderer)  # fmt: skip
        cfg = with_overrides(base, text).resolved()
        t0 = time.time()
        name = text.replace("=", "").replace(",", "_") or "default"
        res = adapt(model, items, cfg, out / f"run_{name}", progress=False, write=False)
        sc = score_before_after(model, res, truth, protocol)
        (out / f"scores_{name}.json").write_text(json.dumps(json_safe(sc), indent=1))
        b, a = sc["before"], sc["after"]
        rows.append(f"| {text} | {b['J']:.4f} | {a['J']:.4f} | {b['pck']:.4f} | {a['pck']:.4f} | "
                    f"{b['chamfer']['symmetric']:.4f} | {a['chamfer']['symmetric']:.4f} | "
                    f"{b['consistency']['pred']['second_difference']:.5f} | "
                    f"{a['consistency']['pred']['second_difference']:.5f} | {time.time() - t0:.0f} |")
        print(rows[-1], flush=True)
    (out / "table.md").write_text("\n".join(rows) + "\n")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

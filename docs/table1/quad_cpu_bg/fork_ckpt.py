"""Fork a stage-1 training checkpoint into a new run folder with other stage-1 loss weights or other data.

An experiment tool: it continues a trained run under another setting with the optimiser state kept, which
``vmr train --resume`` refuses on purpose (a resume must reproduce the run it resumes).

Usage: ``python fork_ckpt.py SRC_DIR DST_DIR BASE_CONFIG_JSON [data=DIR,DIR,...] [lr=RATE] [WEIGHT=VALUE ...]``
(``lr``: the network's Adam rate from here on, set in the config and in the optimiser state's first group;
the learned template keeps its own rate) writes DST_DIR/stage1.ckpt.pt and DST_DIR.config.json (BASE_CONFIG_JSON with the new weights), to be
resumed with ``run_ft.sh DST_DIR STEPS``.
"""

import json
import sys
from pathlib import Path

import torch


def main(argv: list[str]) -> None:
    if len(argv) < 3:
        sys.exit(__doc__)
    src, dst, base = Path(argv[0]), Path(argv[1]), json.loads(Path(argv[2]).read_text())
    bad = [a for a in argv[3:] if "=" not in a]
    if bad:
        sys.exit(f"expected NAME=VALUE, got {bad}")
    args = dict(a.split("=", 1) for a in argv[3:])
    data = args.pop("data", None)
    lr = args.pop("lr", None)
    state = torch.load(src / "stage1.ckpt.pt", map_location="cpu", weights_only=False)
    weights = state["config"]["stage1_weights"]
    for k, v in args.items():
        if k not in weights:
            sys.exit(f"unknown stage-1 weight {k!r}; there are {sorted(weights)}")
        weights[k] = base["stage1_weights"][k] = float(v)
    if data is not None:
        state["config"]["data"] = data
    if lr is not None:
        state["config"]["lr"] = base["lr"] = float(lr)
        state["optimizer"]["param_groups"][0]["lr"] = float(lr)  # group 0 is the network (make_optimizer)
    dst.mkdir(parents=True, exist_ok=True)
    tmp = dst / "stage1.ckpt.pt.tmp"
    torch.save(state, tmp)
    tmp.rename(dst / "stage1.ckpt.pt")
    Path(f"{dst}.config.json").write_text(json.dumps(base, indent=2))
    print("forked", src, "->", dst, "at step", state["step"], "lr", state["config"]["lr"], weights)


if __name__ == "__main__":
    main(sys.argv[1:])

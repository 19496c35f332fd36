"""The ``vmr`` command line: info, render, gradcheck, fit, bench, data."""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path


def _image_size(text: str):
    parts = [int(p) for p in text.lower().replace("x", ",").split(",") if p]
    if len(parts) == 1:
        return parts[0]
    if len(parts) == 2:
        return tuple(parts)
    raise argparse.ArgumentTypeError(f"--image-size {text!r}: expected S or H,W")


def cmd_info(args) -> int:
    import torch

    import renderers

    print(f"vmr {__import__('vmr').__version__}  python {platform.python_version()}  torch {torch.__version__}")
    for mod in ("warp", "drjit", "mitsuba", "trimesh"):
        try:
            m = __import__(mod)
            print(f"{mod:<8} {getattr(m, '__version__', getattr(m, 'config', None) and '?')}")
        except Exception as exc:
            print(f"{mod:<8} not importable ({type(exc).__name__}: {exc})")
    print(f"cpu threads (torch): {torch.get_num_threads()}")
    print(f"cuda: {torch.cuda.is_available()}" + (f" ({torch.cuda.get_device_name(0)})" if torch.cuda.is_available() else ""))
    print("renderers:")
    for name, status in renderers.available().items():
        devices = ""
        if status == "available":
            devices = " devices=" + ",".join(renderers.get(name).devices)
        print(f"  {name:<6} {status}{devices}")
    return 0


def cmd_render(args) -> int:
    import numpy as np
    import torch
    from PIL import Image

    import renderers
    from renderers import cameras as C

    from .fit import load_target

    v, f, colours = load_target(args.mesh)
    size = args.image_size
    hw = (size, size) if isinstance(size, int) else size
    dev = torch.device(args.device)
    verts, faces = torch.as_tensor(v, device=dev), torch.as_tensor(f, device=dev)
    eye = torch.tensor([[2.9 * np.sin(np.radians(args.azimuth)), 1.1, 2.9 * np.cos(np.radians(args.azimuth))]],
                       dtype=torch.float32, device=dev)  # fmt: skip
    cam = C.PerspectiveCamera.look_at(eye, torch.zeros(1, 3, device=dev), 45.0, hw)
    bg = (1.0, 1.0, 1.0) if args.background == "white" else (0.0, 0.0, 0.0)
    settings = renderers.RasterSettings(image_size=hw, sigma=args.sigma, gamma=1e-4, texture_type="vertex",
                                        background=bg)  # fmt: skip
    tex = renderers.face_vertices(torch.as_tensor(colours, device=dev)[None], faces)
    tex = renderers.shading.shade_vertex_textures(tex, verts[None], faces, light_dir=(0.4, 1.0, 0.8))
    fv = renderers.face_vertices(cam.transform(verts[None]), faces)
    with torch.no_grad():
        rgba = renderers.rasterize(fv, tex.clamp(0, 1), settings, renderer=args.renderer)[0]
    img = (rgba[:3].permute(1, 2, 0).cpu().numpy().clip(0, 1) * 255).astype(np.uint8)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(args.out)
    print(f"wrote {args.out} ({hw[0]}x{hw[1]}, {len(f)} faces, renderer {args.renderer})")
    return 0


def cmd_gradcheck(args) -> int:
    import torch

    from . import gradcheck

    names = [n.strip() for n in args.renderers.split(",") if n.strip()]
    import renderers

    for n in names:
        renderers.get(n)  # clear error listing the available ones
    dtype = {"float64": torch.float64, "float32": torch.float32}[args.dtype]
    modes = args.modes.split(",") if args.modes else None
    rows, ok = gradcheck.run(names, args.mesh, dtype, args.image_size, args.seed, modes)
    print(gradcheck.format_table(rows))
    print("all agree" if ok else "DISAGREEMENT beyond tolerance")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0 if ok else 1


def cmd_fit(args) -> int:
    from .fit import FitConfig, fit

    cfg = FitConfig(target=args.target, renderer=args.renderer, views=args.views, steps=args.steps,
                    image_size=args.image_size, seed=args.seed, device=args.device)  # fmt: skip
    summary = fit(cfg, args.out, resume=args.resume, progress=not args.quiet)
    print(json.dumps({k: summary[k] for k in ("iou", "iou_held_out_views", "seconds", "seconds_per_step")}, indent=2))
    print(f"outputs in {args.out}: mesh.obj, fit.gif, fit.mp4, loss.png, summary.json")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vmr", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    sp = sub.add_parser("info", help="versions, available renderers and devices")
    sp.set_defaults(func=cmd_info)

    sp = sub.add_parser("render", help="render a mesh file to a PNG with a default camera")
    sp.add_argument("mesh", help="any mesh file trimesh reads (OBJ, PLY, GLB, ...)")
    sp.add_argument("--renderer", default="torch")
    sp.add_argument("--image-size", type=_image_size, default=256, help="S or H,W")
    sp.add_argument("--sigma", type=float, default=1e-5)
    sp.add_argument("--azimuth", type=float, default=35.0, help="degrees")
    sp.add_argument("--background", choices=("white", "black"), default="white")
    sp.add_argument("--device", default="cpu")
    sp.add_argument("--out", default="image.png")
    sp.set_defaults(func=cmd_render)

    sp = sub.add_parser("gradcheck", help="compare backends' forward and gradients, and with finite differences")
    sp.add_argument("--renderers", default="torch", help="comma-separated backend names")
    sp.add_argument("--mesh", default=None, help="mesh file (default: random triangle soup)")
    sp.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    sp.add_argument("--image-size", type=int, default=24)
    sp.add_argument("--modes", default=None, help="comma-separated subset of: " + ", ".join(
        __import__("vmr.gradcheck", fromlist=["MODES"]).MODES))  # fmt: skip
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--json", default=None, help="also write the table as JSON")
    sp.set_defaults(func=cmd_gradcheck)

    sp = sub.add_parser("fit", help="fit a deformed icosphere to renders of a target mesh")
    sp.add_argument("--target", default=None, help="mesh file (default: the built-in shape)")
    sp.add_argument("--renderer", default="torch")
    sp.add_argument("--views", type=int, default=8)
    sp.add_argument("--steps", type=int, default=200)
    sp.add_argument("--image-size", type=int, default=64)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--device", default="cpu")
    sp.add_argument("--out", default="outputs/fit")
    sp.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=cmd_fit)

    # commands other packages register (vmr_bench: `bench`) through the entry-point group
    # "vmr.commands" (pyproject.toml): vmr never imports them
    from importlib.metadata import entry_points

    for ep in entry_points(group="vmr.commands"):
        try:
            add_command = ep.load()
        except ImportError as exc:
            _missing(sub, ep.name, f"{ep.name} unavailable: {exc}")
        else:
            add_command(sub)
    try:
        from .data.cli import add_data_commands
    except ImportError as exc:
        _missing(sub, "data", f"data tools unavailable: {exc}")
    else:
        add_data_commands(sub)
    return p


def _missing(sub, name: str, why: str) -> None:
    sp = sub.add_parser(name, help=why)
    sp.set_defaults(func=lambda args: (print(why, file=sys.stderr), 2)[1])


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

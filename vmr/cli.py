"""The ``vmr`` command line: info, render, gradcheck, fit, bench, data.

Errors: a user's mistake (:data:`vmr.errors.USER_ERRORS`: a bad argument, a missing or unreadable
file, an unknown renderer) prints one line, ``vmr <command>: error: <message>``, and exits 2;
``vmr --debug ...`` or ``VMR_DEBUG=1`` prints the traceback too. A command that fails removes
the output folders it created while they are still empty. Ctrl-C exits with 130; the long jobs
(``vmr fit``, ``train``, ``adapt``) first save their checkpoint, on SIGTERM as well (exit 143), and say how
to resume.

Threads: torch's intra-op threads are ``--threads``, else ``$OMP_NUM_THREADS``, else the cores
this process may run on; OpenMP threads wait passively (``OMP_WAIT_POLICY=PASSIVE`` unless set),
which keeps the torch backend from collapsing when other processes load the CPU (README).
"""

from __future__ import annotations

import os

# libgomp reads this once, when torch loads it: set before anything imports torch. Spinning
# waiters (the default) cost 5-40x per step when the cores are shared (README, "Threads").
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import traceback  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

from .errors import USER_ERRORS, Interrupted, one_line  # noqa: E402
from .runtime import configure_threads, image_size, positive_int, usable_cores  # noqa: E402,F401

AUTO_HELP = "backend name (torch, warp, drjit) or auto: the fastest available on the device (drjit, warp, torch)"


# ---------------------------------------------------------------------------------------------
# argparse: defaults in every help, errors on one line, named value types


class DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Appends "(default: X)" to an option's help unless the help already states its default."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text.lower() or action.default in (None, argparse.SUPPRESS) or not action.option_strings:
            return text
        return f"{text} (default: %(default)s)" if text else "default: %(default)s"


class RawDescriptionDefaultsFormatter(argparse.RawDescriptionHelpFormatter, DefaultsFormatter):
    """:class:`DefaultsFormatter` that keeps the description's own line breaks."""


class Parser(argparse.ArgumentParser):
    """``ArgumentParser`` with :class:`DefaultsFormatter` (subparsers inherit both) and usage errors
    on one line: ``vmr fit: error: argument --steps: expected a positive integer, got '0'``.

    A subcommand that asks for argparse's ``ArgumentDefaultsHelpFormatter`` gets
    :class:`DefaultsFormatter` too (argparse's would add a second default to a help that states
    its own, "(default 2000) (default: None)", and "(default: None)" to options without one), and
    one that asks for ``RawDescriptionHelpFormatter`` gets :class:`RawDescriptionDefaultsFormatter`,
    so every command's help shows each default once."""

    _FORMATTERS = {None: DefaultsFormatter, argparse.ArgumentDefaultsHelpFormatter: DefaultsFormatter,
                   argparse.RawDescriptionHelpFormatter: RawDescriptionDefaultsFormatter}  # fmt: skip

    def __init__(self, *args, **kwargs):
        asked = kwargs.get("formatter_class")
        kwargs["formatter_class"] = self._FORMATTERS.get(asked, asked)
        super().__init__(*args, **kwargs)

    def add_argument(self, *args, **kwargs):
        action = super().add_argument(*args, **kwargs)
        if action.help is None and action.option_strings and action.default not in (None, argparse.SUPPRESS):
            action.help = "default: %(default)s"
        return action

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


# ---------------------------------------------------------------------------------------------
# commands


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _announce_renderer(name: str, chosen: str, device: str) -> None:
    if name == "auto":
        _log(f"renderer: {chosen} (auto: the fastest available on {device})")


def cmd_info(args) -> int:
    import torch

    import renderers
    from renderers.auto import usable_devices

    print(f"vmr {__import__('vmr').__version__}  python {platform.python_version()}  torch {torch.__version__}")
    for mod in ("warp", "drjit", "mitsuba", "trimesh"):
        try:
            m = __import__(mod)
        except ImportError as exc:
            print(f"{mod:<8} not importable ({type(exc).__name__}: {exc})")
        else:
            print(f"{mod:<8} {getattr(m, '__version__', '?')}")
    print(f"cpu: {usable_cores()} usable cores, torch threads {torch.get_num_threads()}")
    if torch.cuda.is_available():
        names = ", ".join(torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count()))
        print(f"cuda: {torch.cuda.device_count()} GPU(s): {names}")
    else:
        why = "this torch build has no CUDA" if torch.version.cuda is None else "no GPU visible to torch"
        print(f"cuda: not usable ({why})")
    print("renderers (devices that work here):")
    for name, status in renderers.available().items():
        where = f"  devices: {','.join(usable_devices(name))}" if status == "available" else ""
        print(f"  {name:<6} {status}{where}")
    return 0


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")  # what vmr render writes (PIL)


def cmd_render(args) -> int:
    import numpy as np
    import torch
    from PIL import Image

    import renderers
    from renderers import cameras as C
    from renderers.auto import resolve

    from .fit import load_target

    out = Path(args.out)
    if out.suffix.lower() not in IMAGE_SUFFIXES:
        raise ValueError(f"--out {args.out!r}: expected an image file name ending in one of {', '.join(IMAGE_SUFFIXES)}")
    renderer = resolve(args.renderer, args.device)
    v, f, colours = load_target(args.mesh)
    _announce_renderer(args.renderer, renderer, args.device)  # once the inputs are known to be good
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
        rgba = renderers.rasterize(fv, tex.clamp(0, 1), settings, renderer=renderer)[0]
    img = (rgba[:3].permute(1, 2, 0).cpu().numpy().clip(0, 1) * 255).astype(np.uint8)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(out)
    print(f"wrote {out} ({hw[0]}x{hw[1]}, {len(f)} faces, renderer {renderer})")
    return 0


def cmd_gradcheck(args) -> int:
    import torch

    import renderers

    from . import gradcheck

    names = [n.strip() for n in args.renderers.split(",") if n.strip()]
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
    summary = fit(cfg, args.out, resume=args.resume, progress=not args.quiet, log=_log)
    print(json.dumps({k: summary[k] for k in ("iou", "iou_held_out_views", "seconds", "seconds_per_step")}, indent=2))
    print(f"outputs in {args.out}: {', '.join(summary['files'].values())}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="vmr", description="vmr: differentiable soft rasterization and mesh reconstruction.",
               epilog="vmr COMMAND --help shows the options of a command, each with its default.")  # fmt: skip
    p.add_argument("--debug", action="store_true", help="print the traceback of errors too (or set VMR_DEBUG=1)")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="CPU threads of torch and the warp backend (default: $OMP_NUM_THREADS, else the usable cores)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sp = sub.add_parser("info", help="versions, available renderers and the devices that work")
    sp.set_defaults(func=cmd_info)

    sp = sub.add_parser("render", help="render a mesh file to a PNG with a default camera")
    sp.add_argument("mesh", help="any mesh file trimesh reads (OBJ, PLY, GLB, ...)")
    sp.add_argument("--renderer", default="auto", help=AUTO_HELP)
    sp.add_argument("--image-size", type=image_size, default=256, help="S or H,W in pixels")
    sp.add_argument("--sigma", type=float, default=1e-5, help="edge softness (RasterSettings.sigma)")
    sp.add_argument("--azimuth", type=float, default=35.0, help="camera azimuth in degrees")
    sp.add_argument("--background", choices=("white", "black"), default="white", help="background colour")
    sp.add_argument("--device", default="cpu", help="torch device: cpu or cuda")
    sp.add_argument("--out", default="image.png", help="PNG to write")
    sp.set_defaults(func=cmd_render)

    from .gradcheck import MODES

    sp = sub.add_parser("gradcheck", help="compare backends' forward and gradients, and with finite differences")
    sp.add_argument("--renderers", default="torch", help="comma-separated backend names")
    sp.add_argument("--mesh", default=None, help="mesh file (default: a random triangle soup)")
    sp.add_argument("--dtype", choices=("float64", "float32"), default="float64", help="dtype of the inputs")
    sp.add_argument("--image-size", type=positive_int, default=24, help="side of the square image in pixels")
    sp.add_argument("--modes", default=None, help="comma-separated subset of: " + ", ".join(MODES) + " (default: all)")
    sp.add_argument("--seed", type=int, default=0, help="seed of the random inputs")
    sp.add_argument("--json", default=None, help="also write the table as JSON to this file (default: no JSON)")
    sp.set_defaults(func=cmd_gradcheck)

    sp = sub.add_parser("fit", help="fit a deformed icosphere to renders of a target mesh")
    sp.add_argument("--target", default=None, help="mesh file (default: the built-in shape)")
    sp.add_argument("--renderer", default="auto", help=AUTO_HELP)
    sp.add_argument("--views", type=positive_int, default=8, help="training cameras around the target")
    sp.add_argument("--steps", type=positive_int, default=200, help="optimisation steps (more extend a --resume)")
    sp.add_argument("--image-size", type=positive_int, default=64, help="side of the training images in pixels")
    sp.add_argument("--seed", type=int, default=0, help="torch seed")
    sp.add_argument("--device", default="cpu", help="torch device: cpu or cuda")
    sp.add_argument("--out", default="outputs/fit", help="output folder")
    sp.add_argument("--resume", action="store_true",
                    help="continue OUT/checkpoint.pt (same settings; more --steps extend it); "
                         "without one, say so and start at step 0")  # fmt: skip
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
    from .model.cli import add_model_commands
    from .model.evaluate import add_evaluate_command
    from .model.predict import add_predict_command

    add_model_commands(sub)
    add_predict_command(sub)
    add_evaluate_command(sub)
    from .adapt.cli import add_adapt_command
    from .adapt.harness import add_evaluate_video_command
    from .adapt.many import add_adapt_many_command
    from .demo import add_demo_command
    from .segment import add_train_segmenter_command

    add_adapt_command(sub)
    add_adapt_many_command(sub)
    add_evaluate_video_command(sub)
    add_demo_command(sub)
    add_train_segmenter_command(sub)
    return p


def _missing(sub, name: str, why: str) -> None:
    sp = sub.add_parser(name, help=why)
    sp.set_defaults(func=lambda args: (print(why, file=sys.stderr), 2)[1])


# ---------------------------------------------------------------------------------------------
# main


def _new_dirs(out) -> list[Path]:
    """The folders that writing ``out`` (a folder or a file path) may create: those of ``out`` and
    its parents that do not exist now, deepest first."""
    if not out:
        return []
    p = Path(out).absolute()
    return [d for d in (p, *p.parents) if not d.exists()]


def _remove_if_empty(dirs: list[Path]) -> None:
    for d in dirs:  # deepest first, so a parent is empty once its new children are gone
        try:
            d.rmdir()
        except OSError:  # not there, not a folder, or not empty: it keeps what the command wrote
            pass


def _command_name(args) -> str:
    parts = ["vmr", getattr(args, "command", None), getattr(args, "data_command", None)]
    return " ".join(p for p in parts if p)


def _plain_user_warnings(prog: str, previous) -> None:
    """Show ``UserWarning`` (the project's own warnings) as ``prog: warning: message``, without the source line;
    every other warning keeps the ``previous`` format."""

    def fmt(message, category, filename, lineno, line=None):
        if category is UserWarning:
            return f"{prog}: warning: {message}\n"
        return previous(message, category, filename, lineno, line)

    warnings.formatwarning = fmt


#: Options of a run's first start that --resume refuses (the checkpoint records the restart): dropped from the hint.
_START_ONLY = ("--restart-from", "--restart-ramp")


def _resume_hint(argv: list[str]) -> str:
    kept, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a in _START_ONLY:
            skip = True  # its value follows
        elif not a.startswith(tuple(f"{o}=" for o in _START_ONLY)):
            kept.append(a)
    return "vmr " + shlex.join(kept if "--resume" in kept else [*kept, "--resume"])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    debug = args.debug or os.environ.get("VMR_DEBUG", "").strip() not in ("", "0")
    prog = _command_name(args)
    previous = warnings.formatwarning
    if not debug:
        _plain_user_warnings(prog, previous)
    created = _new_dirs(getattr(args, "out", None))
    try:
        return _run(args, argv, prog, debug, created)
    finally:  # main() called in-process (tests, notebooks) leaves the warning format as it found it
        warnings.formatwarning = previous


def _run(args, argv: list[str], prog: str, debug: bool, created: list[Path]) -> int:
    try:
        configure_threads(args.threads)
        if getattr(args, "device", None) is not None:  # every command's --device, checked before any work
            from renderers.auto import check_device

            check_device(args.device)
        return int(args.func(args) or 0)
    except Interrupted as exc:
        _remove_if_empty(created)
        hint = f"; resume with: {_resume_hint(argv)}" if exc.checkpoint is not None else ""
        print(f"{prog}: {one_line(exc)}{hint}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        _remove_if_empty(created)
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except USER_ERRORS as exc:
        _remove_if_empty(created)
        if debug:
            traceback.print_exc()
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except BaseException:
        _remove_if_empty(created)
        raise


if __name__ == "__main__":
    sys.exit(main())

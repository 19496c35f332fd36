"""``vmr adapt-many``: one adaptation (:func:`vmr.adapt.adapt.adapt`) per video of a list.

``vmr adapt-many --videos LIST --out DIR [--checkpoint C | --category K] [--workers N] [--ray [ADDRESS]]
[adapt options ...]`` (the options of ``vmr adapt`` but ``--video/--masks/--out/--resume``).

LIST is a text file (``.txt``, ``.list``, ``.lst``) with one video per line, ``video_path [masks_path] [name]``
(fields split as a shell does, so quote a path with spaces; ``#`` starts a comment; ``-`` for
masks_path: none, as for a rendered video or DAVIS frames; relative paths are relative to the list
file's folder), or a comma-separated list of such entries (relative to the working directory).
A video is what ``vmr adapt --video`` reads (:func:`vmr.adapt.cli.open_video`); its name (default:
the video's file stem or folder name) is its output folder ``DIR/<name>/``.

Every video is resumable: ``adapt(..., resume=True)`` continues an interrupted video after its last
finished window (its ``adapt.ckpt.pt``). A video whose ``DIR/<name>/done.json`` exists (written
atomically after its outputs) is skipped. A video that fails is reported (status "failed" and its
error line) and the others go on; the command exits 1 when any failed. Videos and masks paths that do
not exist here are named in one warning before any video runs (:func:`missing_inputs`).

At the end: a table (per video: frames, windows, seconds, J before / after where scored, status),
printed and written to ``DIR/summary.md``, and ``DIR/summary.json`` (:func:`write_summary`).

Where the videos run: a local process pool (``concurrent.futures``, spawn context) of ``--workers``
processes, each with cores // workers torch threads (cores: ``vmr --threads``, else the usable
cores); with ``--ray``, one Ray task per video asking for that many CPUs (capped at the largest
node's), on the cluster at ADDRESS (``auto``, ``host:port``; without ADDRESS ``$RAY_ADDRESS`` or a
new local cluster). Ray is an optional extra (``pip install -e '.[ray]'``); every path must be
readable (and ``DIR`` writable) at the same absolute path on every node.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from .config import AdaptConfig

DONE = "done.json"
SUMMARY_JSON = "summary.json"
SUMMARY_MD = "summary.md"
LIST_SUFFIXES = (".txt", ".list", ".lst")
STATUSES = ("done", "skipped", "failed")
RAY_EXTRA = "pip install -e '.[ray]' (the optional extra ray = ray[default])"


# ------------------------------------------------------------------------------ the list


@dataclass(frozen=True)
class VideoJob:
    """One video of the list: absolute ``video`` and ``masks`` (None: the video's own or DAVIS's) paths,
    ``name`` (its output folder ``DIR/<name>``) and ``origin`` (where the list said it, for errors)."""

    video: str
    masks: str | None
    name: str
    origin: str


def default_name(video) -> str:
    """The output name of a video: a file's stem, a folder's name (DAVIS ``JPEGImages/480p/bear``: "bear")."""
    video = Path(video)
    return video.stem if video.suffix and not video.is_dir() else video.name


def check_name(name: str, origin: str) -> str:
    """``name`` when it is one plain path component (ValueError naming ``origin`` otherwise)."""
    if not name or name in (".", "..") or "/" in name or "\\" in name or name.startswith("."):
        raise ValueError(f"{origin}: name {name!r}: expected one folder name (no '/', not starting with '.')")
    return name


def parse_entry(text: str, base: Path, origin: str) -> VideoJob | None:
    """The :class:`VideoJob` of one entry ``video_path [masks_path] [name]`` (None: blank or a comment).

    Relative paths are joined to ``base``; ValueError naming ``origin`` for a malformed entry.
    """
    try:
        fields = shlex.split(text, comments=True)
    except ValueError as exc:
        raise ValueError(f"{origin}: {exc} in {text.strip()!r}") from None
    if not fields:
        return None
    if len(fields) > 3:
        raise ValueError(f"{origin}: expected 'video_path [masks_path] [name]', got {len(fields)} fields: {text!r}")
    video = (base / fields[0]).resolve()
    masks = None if len(fields) < 2 or fields[1] == "-" else str((base / fields[1]).resolve())
    name = check_name(fields[2] if len(fields) == 3 else default_name(video), origin)
    return VideoJob(str(video), masks, name, origin)


def read_video_list(spec: str) -> list[VideoJob]:
    """The videos of ``--videos`` (module docstring): a list file or comma-separated entries.

    Raises ValueError (no video, a malformed line, two videos with one name) or FileNotFoundError
    (a list-file name that does not exist). Videos are not opened here: a missing video fails alone.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError("--videos: expected a list file or comma-separated videos, got an empty value")
    path = Path(spec)
    if path.suffix.lower() in LIST_SUFFIXES and "," not in spec:
        if not path.is_file():
            raise FileNotFoundError(f"--videos {spec}: no such list file")
        base = path.resolve().parent
        entries = [(line, f"{path}:{k}") for k, line in enumerate(path.read_text().splitlines(), 1)]
    else:
        base = Path.cwd()
        entries = [(part, f"--videos entry {k}") for k, part in enumerate(spec.split(","), 1)]
    jobs = [job for text, origin in entries if (job := parse_entry(text, base, origin)) is not None]
    if not jobs:
        raise ValueError(f"--videos {spec}: no video in it")
    seen: dict[str, VideoJob] = {}
    for job in jobs:
        if job.name in seen:
            raise ValueError(f"{job.origin}: the name {job.name!r} is also {seen[job.name].origin}'s; give one of "
                             "them a name (third field)")  # fmt: skip
        seen[job.name] = job
    return jobs


def missing_inputs(jobs: list[VideoJob]) -> list[str]:
    """One line per job whose video or masks path does not exist ("name: no video PATH" /
    "name: no masks PATH"), in the list's order: :func:`run_many` warns about them before any
    video runs (they still run, and fail alone)."""
    lines = []
    for job in jobs:
        if not Path(job.video).exists():
            lines.append(f"{job.name}: no video {job.video}")
        elif job.masks is not None and not Path(job.masks).exists():
            lines.append(f"{job.name}: no masks {job.masks}")
    return lines


# ------------------------------------------------------------------------------ one video


@dataclass(frozen=True)
class ManySettings:
    """What every video shares: the absolute ``model`` file, the crop ``image_size`` S, the
    :class:`AdaptConfig` and the torch ``threads`` of each worker."""

    model: str
    image_size: int
    config: AdaptConfig
    threads: int


def record_of(job: VideoJob, status: str, **fields) -> dict:
    """A summary row: name, video, masks, status and frames / windows / seconds / J_before / J_after / error."""
    if status not in STATUSES:
        raise ValueError(f"status: expected one of {STATUSES}, got {status!r}")
    row = {"name": job.name, "video": job.video, "masks": job.masks, "status": status, "frames": None,
           "windows": None, "seconds": None, "J_before": None, "J_after": None, "error": None}  # fmt: skip
    unknown = set(fields) - set(row)
    if unknown:
        raise TypeError(f"record_of: unknown fields {sorted(unknown)}")
    row.update(fields)
    return row


def failed_record(job: VideoJob, exc: BaseException, seconds: float | None = None) -> dict:
    """The "failed" row of ``job``: ``error`` is the exception's type and one-line message."""
    from vmr.errors import one_line

    return record_of(job, "failed", error=f"{type(exc).__name__}: {one_line(exc)}", seconds=seconds)


def _score(metrics: dict, stage: str, key: str) -> float | None:
    value = ((metrics.get("video") or {}).get(stage) or {}).get(key)
    return None if value is None or (isinstance(value, float) and math.isnan(value)) else float(value)


def headline_metrics(metrics: dict) -> dict:
    """{"J", "F", "mask_iou"}: each {"before", "after"} (None where not scored) of a run's ``metrics.json``."""
    iou = metrics.get("mask_iou") or {}
    out = {k: {s: _score(metrics, s, k) for s in ("before", "after")} for k in ("J", "F")}
    out["mask_iou"] = {s: (iou.get(s) or {}).get("all") for s in ("before", "after")}
    return out


def adapt_video(job: VideoJob, settings: ManySettings, out: Path) -> dict:
    """Adapt a fresh copy of the model to ``job``'s video into ``out`` (resuming its checkpoint) and
    write ``out/done.json`` (its row and headline metrics) atomically last; returns the row."""
    from vmr.checkpoint import atomic_write_text
    from vmr.model.predict import load_predictor_model

    from .adapt import adapt
    from .cli import open_video

    t0 = time.time()
    model = load_predictor_model(settings.model, "cpu")
    items, names, gt = open_video(job.video, job.masks, settings.image_size)
    result = adapt(model, items, settings.config, out, resume=True, progress=False, names=names, gt_masks=gt)
    head = headline_metrics(result.metrics)
    row = record_of(job, "done", frames=len(result.frames), windows=len(result.windows),
                    seconds=time.time() - t0, J_before=head["J"]["before"], J_after=head["J"]["after"])  # fmt: skip
    done = {**row, "renderer": result.renderer, "adapt_seconds": sum(w["seconds"] for w in result.log),
            "metrics": head, "metrics_file": "metrics.json"}  # fmt: skip
    atomic_write_text(out / DONE, json.dumps(done, indent=1))
    return row


def run_video(job: VideoJob, settings: ManySettings, out_root: str) -> dict:
    """The worker's task: :func:`adapt_video` into ``out_root/<name>`` with ``settings.threads`` torch
    threads; a video's failure becomes its "failed" row (never raised: the other videos go on)."""
    from vmr.runtime import configure_threads

    configure_threads(settings.threads)
    t0 = time.time()
    try:
        return adapt_video(job, settings, Path(out_root) / job.name)
    except Exception as exc:  # noqa: BLE001 - reported in the summary; Ctrl-C (BaseException) still stops
        return failed_record(job, exc, time.time() - t0)


def finished_record(job: VideoJob, out_root: Path) -> dict | None:
    """The "skipped" row of a video whose ``done.json`` exists (its stored numbers), else None."""
    path = out_root / job.name / DONE
    if not path.is_file():
        return None
    stored = json.loads(path.read_text())
    keep = {k: stored.get(k) for k in ("frames", "windows", "seconds", "J_before", "J_after")}
    return record_of(job, "skipped", **keep)


# ------------------------------------------------------------------------------ pools


def run_pool(jobs: list[VideoJob], settings: ManySettings, out_root: Path, workers: int, on_row) -> None:
    """Run ``jobs`` on a spawn-context process pool of ``workers``; ``on_row(row)`` as each finishes.

    A worker that dies (killed, out of memory) fails the videos it broke ("BrokenProcessPool").
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(run_video, job, settings, str(out_root)): job for job in jobs}
        try:
            for fut in as_completed(futures):
                try:
                    row = fut.result()
                except Exception as exc:  # noqa: BLE001 - the process, not the video, failed
                    row = failed_record(futures[fut], exc)
                on_row(row)
        except KeyboardInterrupt:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def import_ray():
    """The ``ray`` module, or ImportError naming the extra that installs it."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError(f"--ray needs Ray, which is not installed ({exc.msg}): {RAY_EXTRA}") from None
    return ray


def largest_node_cpus(ray) -> int:
    """The CPUs of the cluster's largest live node (a task asking for more would never start)."""
    cpus = [node.get("Resources", {}).get("CPU", 0) for node in ray.nodes() if node.get("Alive")]
    return max(1, int(max(cpus, default=1)))


def run_ray(jobs: list[VideoJob], settings: ManySettings, out_root: Path, on_row, address: str | None = None,
            init: dict | None = None) -> None:  # fmt: skip
    """Run ``jobs`` as Ray tasks (``settings.threads`` CPUs each, capped at the largest node's) on the
    cluster at ``address`` (None: ``$RAY_ADDRESS`` or a new local one; ``init``: more ``ray.init``
    arguments); ``on_row(row)`` as each finishes. Ray is shut down after if this call started it."""
    import dataclasses

    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        ray.init(address=address or None, **(init or {}))
    try:
        cpus = min(settings.threads, largest_node_cpus(ray))
        settings = dataclasses.replace(settings, threads=cpus)
        task = ray.remote(num_cpus=cpus, max_retries=0)(run_video)
        refs = {task.remote(job, settings, str(out_root)): job for job in jobs}
        waiting = list(refs)
        while waiting:
            ready, waiting = ray.wait(waiting, num_returns=1)
            try:
                row = ray.get(ready[0])
            except Exception as exc:  # noqa: BLE001 - the task's worker died, not the video's adaptation
                row = failed_record(refs[ready[0]], exc)
            on_row(row)
    finally:
        if started:
            ray.shutdown()


# ------------------------------------------------------------------------------ all of it


def run_many(jobs: list[VideoJob], settings: ManySettings, out, workers: int = 1, ray: bool = False,
             ray_address: str | None = None, ray_init: dict | None = None,
             progress: bool = True) -> list[dict]:  # fmt: skip
    """Adapt to every video of ``jobs`` into ``out/<name>``, skipping finished ones; writes the
    summary (:func:`write_summary`) and returns its rows in the list's order.

    workers: concurrent videos of the process pool (>= 1); ray: run on Ray instead
    (:func:`run_ray` with ``ray_address`` / ``ray_init``); progress: a line per finished video.
    """
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"--workers: expected a positive integer, got {workers!r}")
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict] = {}
    pending = []
    for job in jobs:
        skipped = finished_record(job, out)
        if skipped is None:
            pending.append(job)
        else:
            rows[job.name] = skipped
    missing = missing_inputs(pending)
    if missing:  # said before the others' long runs, not only in the summary at the end
        warnings.warn(f"{len(missing)} of {len(pending)} videos to adapt will fail: " + "; ".join(missing),
                      stacklevel=2)  # fmt: skip
    if progress:
        print(f"{len(jobs)} videos: {len(rows)} already done, {len(pending)} to adapt "
              f"({'Ray' if ray else f'{min(workers, max(len(pending), 1))} worker processes'}, "
              f"{settings.threads} threads each)")  # fmt: skip

    def on_row(row: dict) -> None:
        rows[row["name"]] = row
        if progress:
            print(f"[{len(rows)}/{len(jobs)}] {row_line(row)}", flush=True)

    if pending and ray:
        run_ray(pending, settings, out, on_row, ray_address, ray_init)
    elif pending:
        run_pool(pending, settings, out, min(workers, len(pending)), on_row)
    ordered = [rows[job.name] for job in jobs]
    write_summary(ordered, out)
    return ordered


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def row_line(row: dict) -> str:
    """One line of a finished video: name, status, seconds, J before -> after or the error."""
    if row["status"] == "failed":
        return f"{row['name']}: failed: {row['error']}"
    return (f"{row['name']}: {row['status']}, {row['frames']} frames in {_fmt(row['seconds'], 1)} s, "
            f"J {_fmt(row['J_before'])} -> {_fmt(row['J_after'])}")  # fmt: skip


#: (row key, column title) of the summary table.
SUMMARY_COLUMNS = (
    ("name", "video"), ("frames", "frames"), ("windows", "windows"), ("seconds", "time (s)"),
    ("J_before", "J before"), ("J_after", "J after"), ("status", "status"), ("error", "error"),
)  # fmt: skip


def summary_table(rows: list[dict]) -> str:
    """The rows as a Markdown table (:data:`SUMMARY_COLUMNS`; "|" in an error shown as "/")."""
    lines = ["| " + " | ".join(label for _, label in SUMMARY_COLUMNS) + " |",
             "|" + "|".join("---" for _ in SUMMARY_COLUMNS) + "|"]  # fmt: skip
    for row in rows:
        cells = [_fmt(row[k], 1 if k == "seconds" else 3).replace("|", "/") for k, _ in SUMMARY_COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_summary(rows: list[dict], out: Path) -> dict:
    """Write ``out/summary.json`` ({"videos": rows, "counts": {status: n}}) and ``out/summary.md``
    (:func:`summary_table`) atomically; returns the JSON's dict."""
    from vmr.checkpoint import atomic_write_text

    summary = {"videos": rows, "counts": {s: sum(r["status"] == s for r in rows) for s in STATUSES}}
    atomic_write_text(out / SUMMARY_JSON, json.dumps(summary, indent=1))
    atomic_write_text(out / SUMMARY_MD, f"# vmr adapt-many: {out}\n\n{summary_table(rows)}\n")
    return summary


# ------------------------------------------------------------------------------ the command


def settings_from_args(args, workers: int) -> ManySettings:
    """The :class:`ManySettings` of parsed arguments (the model loaded once, to fail early and read S)."""
    from vmr.model.predict import DEFAULT_IMAGE_SIZE, load_predictor_model, resolve_model_path
    from vmr.runtime import usable_cores

    from .cli import config_from_args

    config = config_from_args(args)
    if args.image_size is not None and args.image_size < 32:
        raise ValueError(f"--image-size {args.image_size}: expected >= 32")
    path = resolve_model_path(args.checkpoint, args.category).resolve()
    meta = getattr(load_predictor_model(path, "cpu"), "meta", {}) or {}
    size = int(args.image_size or meta.get("image_size") or DEFAULT_IMAGE_SIZE)
    cores = getattr(args, "threads", None) or usable_cores()
    return ManySettings(str(path), size, config, max(1, cores // workers))


def add_adapt_many_command(sub) -> argparse.ArgumentParser:
    """Register ``adapt-many`` on the ``vmr`` command's subparsers."""
    from vmr.runtime import positive_int

    from .cli import add_adapt_options

    sp = sub.add_parser("adapt-many", help="adapt a trained model to each video of a list (resumable, in parallel)",
                        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sp.add_argument("--videos", required=True, metavar="LIST",
                    help="list file (.txt: 'video_path [masks_path] [name]' per line, # comments) or "
                         "comma-separated videos")  # fmt: skip
    sp.add_argument("--out", required=True, help="output folder: DIR/<name>/ per video, summary.json, summary.md")
    sp.add_argument("--workers", type=positive_int, default=1,
                    help="videos adapted at once (each with cores // workers torch threads)")  # fmt: skip
    sp.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                    help=f"run on a Ray cluster (auto, host:port; none: $RAY_ADDRESS or a local one); {RAY_EXTRA}")
    add_adapt_options(sp)
    sp.set_defaults(func=cmd_adapt_many)
    return sp


def cmd_adapt_many(args) -> int:
    """0 when every video is done (or was), 1 when any failed; bad arguments raise (exit 2)."""
    jobs = read_video_list(args.videos)
    if args.ray is not None:
        import_ray()  # before anything runs: a missing extra is a one-line error
    workers = min(args.workers, len(jobs))
    settings = settings_from_args(args, workers)
    rows = run_many(jobs, settings, args.out, workers=workers, ray=args.ray is not None,
                    ray_address=args.ray or None, progress=not args.quiet)  # fmt: skip
    print(summary_table(rows))
    failed = [r["name"] for r in rows if r["status"] == "failed"]
    if failed:
        print(f"{len(failed)} of {len(rows)} videos failed: {', '.join(failed)} (rerun to retry them)")
        return 1
    print(f"summary in {Path(args.out) / SUMMARY_MD} and {SUMMARY_JSON}")
    return 0

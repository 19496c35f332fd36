"""Training curves: ``vmr train``'s ``log.csv`` drawn as one PNG (``curves.png`` in the run folder).

The log has rows ``stage, step, key, value``: every 10th step the weighted loss terms, ``total``, ``lr``
and ``phase_<name>`` (1 in the phase that step belongs to); at each validation ``val_iou_hard``,
``val_iou``, ``val_pck`` and ``val_images``. A run resumed from a checkpoint logs again the steps between that checkpoint and
the interruption: the last row of a (stage, step, key) wins, which is the run that went on.

The figure has one column per stage and three rows: the weighted loss terms (a running mean over
``window`` logged rows, log scale; the phase boundaries as dotted lines), the validation mask IoUs (hard
silhouette solid, soft dotted) and PCK, and the network's learning rate.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from vmr.checkpoint import atomic_write

#: per-row keys that are not loss terms
_NOT_TERMS = ("lr", "sigma", "val_iou", "val_iou_hard", "val_pck", "val_images", "template_update_max_move")


def read_log(path) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """``log.csv`` as ``{stage: {key: (steps, values)}}``, steps increasing, one value per step (the last
    row written for it). Raises ``ValueError`` naming the file for a file that is not such a log."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such training log (vmr train writes OUT/log.csv)")
    rows: dict[tuple[str, str], dict[int, float]] = {}
    order: list[str] = []
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header != ["stage", "step", "key", "value"]:
            raise ValueError(f"{path}: not a vmr train log (its first line is {header}, expected stage,step,key,value)")
        for n, row in enumerate(reader, start=2):
            if not row:
                continue
            try:
                stage, step, key, value = row[0], int(row[1]), row[2], float(row[3])
            except (IndexError, ValueError):
                raise ValueError(f"{path}, line {n}: expected stage,step,key,value, got {row}") from None
            if stage not in order:
                order.append(stage)
            rows.setdefault((stage, key), {})[step] = value
    out: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {s: {} for s in order}
    for (stage, key), by_step in rows.items():
        steps = np.array(sorted(by_step), dtype=np.int64)
        out[stage][key] = (steps, np.array([by_step[s] for s in steps], dtype=np.float64))
    return out


def running_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Concretely, out[i] = mean(values[max(0, i - window + 1) : i + 1]) (the first ones over fewer)."""
    if window <= 1 or values.size == 0:
        return values
    c = np.cumsum(np.concatenate([[0.0], values]))
    i = np.arange(1, values.size + 1)
    lo = np.maximum(i - window, 0)
    return (c[i] - c[lo]) / (i - lo)


def phase_starts(log: dict[str, tuple[np.ndarray, np.ndarray]]) -> list[tuple[str, int]]:
    """The phases of one stage as (name, first logged step), in step order."""
    starts = [(k[len("phase_"):], int(steps[0])) for k, (steps, _) in log.items() if k.startswith("phase_") and steps.size]
    return sorted(starts, key=lambda p: p[1])


def plot_curves(log_path, png_path, window: int = 20) -> Path:
    """Draw ``log_path`` (a ``log.csv``) into ``png_path``, written atomically; returns the PNG's path."""
    from matplotlib.figure import Figure  # no pyplot: the caller's backend and open figures are left alone

    log = read_log(log_path)
    if not log:
        raise ValueError(f"{log_path}: the log has no rows yet")
    stages = list(log)
    fig = Figure(figsize=(6.5 * len(stages), 8.5), dpi=100)
    axes = fig.subplots(3, len(stages), squeeze=False, sharex="col", gridspec_kw={"height_ratios": [3, 2, 1]})
    for col, stage in enumerate(stages):
        keys = log[stage]
        loss_ax, val_ax, lr_ax = axes[:, col]
        terms = [k for k in keys if k not in _NOT_TERMS and not k.startswith("phase_")]
        for k in sorted(terms, key=lambda k: (k != "total", k)):
            steps, values = keys[k]
            loss_ax.plot(steps, np.maximum(running_mean(values, window), 1e-8), label=k,
                         lw=2.0 if k == "total" else 1.0, color="k" if k == "total" else None)  # fmt: skip
        loss_ax.set_yscale("log")
        loss_ax.set_title(f"{stage}: weighted loss terms (running mean of {window} logged steps)")
        loss_ax.legend(fontsize=7, ncol=2)
        for ax in (loss_ax, val_ax, lr_ax):
            for name, start in phase_starts(keys)[1:]:
                ax.axvline(start, color="0.5", ls=":", lw=1)
                if ax is loss_ax:
                    ax.annotate(name, (start, 1.0), xycoords=("data", "axes fraction"), va="top", fontsize=7)
        for k, style in (("val_iou_hard", "o-"), ("val_iou", "o:"), ("val_pck", "s-")):
            if k in keys:
                steps, values = keys[k]
                val_ax.plot(steps, values, style, ms=3, label=f"{k[4:]} (last {values[-1]:.3f})")
        val_ax.set_title("validation")
        val_ax.set_ylim(0, 1)
        val_ax.grid(alpha=0.3)
        if val_ax.lines:
            val_ax.legend(fontsize=8, loc="lower right")
        if "lr" in keys:
            lr_ax.plot(*keys["lr"], color="tab:purple")
            lr_ax.set_yscale("log")
        lr_ax.set_ylabel("network lr")
        lr_ax.set_xlabel("step")
    fig.tight_layout()
    return atomic_write(png_path, lambda fh: fig.savefig(fh, format="png"))

"""Model files: the weights of a :class:`CategoryModel` (fp16 by default) with what rebuilds it.

A model file is a ``torch.save`` dict {"format": "vmr-model", "version": 1, "description":
CategoryModel.describe(), "state": state_dict (floating tensors fp16 unless ``half=False``),
"meta": free-form JSON (stage, steps, data, metrics)}. Shipped models (``models/*.pt``) are such
files; ``--checkpoint`` accepts one or a training checkpoint (``*.ckpt.pt``).
"""

from __future__ import annotations

from pathlib import Path

from vmr.checkpoint import atomic_torch_save, load_checkpoint

from .model import CategoryModel, build_model

FORMAT = "vmr-model"


def save_model(path, model: CategoryModel, meta: dict | None = None, half: bool = True) -> Path:
    """Write ``model`` to ``path`` atomically; fp16 floating tensors when ``half``."""
    state = {k: (v.detach().cpu().half() if half and v.is_floating_point() else v.detach().cpu())
             for k, v in model.state_dict().items()}  # fmt: skip
    return atomic_torch_save({"format": FORMAT, "version": 1, "description": model.describe(), "state": state,
                              "meta": dict(meta or {})}, Path(path))  # fmt: skip


def load_model(path, device="cpu") -> CategoryModel:
    """A :class:`CategoryModel` from a model file or a training checkpoint, in float32 on ``device``."""
    data = load_checkpoint(path, map_location="cpu")
    if data.get("format") == FORMAT:
        model = build_model(data["description"], data["state"])
        model.meta = data.get("meta", {})
    elif "model_description" in data and "model" in data:
        model = build_model(data["model_description"], data["model"])
        model.meta = {"stage": data.get("stage"), "step": data.get("step"),
                      "image_size": int(data["start"]["image_size"]) if "image_size" in data.get("start", {}) else None}
    else:
        raise ValueError(f"{path}: neither a vmr model file nor a training checkpoint (keys: {sorted(data)[:8]})")
    return model.to(device).eval()


def export_weights(src, dst) -> Path:
    """An fp16 model file of a training checkpoint ``src`` (or a model file), recording the stage and step
    its weights reached (``meta["stage"]``, ``meta["step"]``), so ``vmr train --restart-from`` continues it."""
    model = load_model(src)
    return save_model(dst, model, dict(model.meta, exported_from=str(src)))

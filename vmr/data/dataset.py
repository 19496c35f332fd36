"""``torch.utils.data.Dataset`` readers of the folders made by ``vmr data collection`` / ``vmr data video``.

Both read lazily (index / annotation JSON at construction, images per item) and return the
same item dict as :class:`vmr.data.realvideo.RealVideo`, plus ground truth::

    {"image": (3, S, S) float32 [0, 1], "mask": (1, S, S) float32 {0, 1},
     "keypoints": (K, 3) float32 (u, v, visible) in crop pixels (u right, v down, pixel centre c at c),
     "camera": {"K": (3, 3), "R": (3, 3), "t": (3,), "scale": (1,), "translation": (2,),
                "quaternion": (4,)} float32 tensors (OpenCV camera and its weak-perspective twin),
     "crop": CropRecord dict, "id": str, "asset": str, "split": str (collections),
     "frame_index": int (videos), "frame_time": float,
     "vertices": (V, 3) float32 and "faces": (F, 3) int64 when ``load_mesh``}

Collections mixing categories have different keypoint counts per item; keep one category per
collection (or a custom collate) when batching.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from vmr.data.collection import SPLITS


def _image(path) -> torch.Tensor:
    a = np.asarray(Image.open(path).convert("RGB"), dtype=np.float32) / 255.0
    return torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)))


def _mask(path) -> torch.Tensor:
    return torch.from_numpy((np.asarray(Image.open(path).convert("L")) > 127).astype(np.float32))[None]


def _keypoints(kp: dict) -> torch.Tensor:
    uv = np.asarray(kp["uv"], np.float32).reshape(-1, 2)
    vis = np.asarray(kp["visible"], np.float32).reshape(-1, 1)
    return torch.from_numpy(np.concatenate([uv, vis], 1))


def _camera(cam: dict) -> dict:
    wp = cam["weak_perspective"]
    f = lambda x: torch.tensor(x, dtype=torch.float32)  # noqa: E731
    return {"K": f(cam["K"]), "R": f(cam["R"]), "t": f(cam["t"]), "scale": f([wp["scale"]]),
            "translation": f(wp["translation"]), "quaternion": f(wp["quaternion"])}  # fmt: skip


def _read_index(root: Path, kind: str) -> dict:
    p = root / "index.json"
    if not p.exists():
        raise FileNotFoundError(f"{root} has no index.json; make it with `vmr data {kind} --out {root}`")
    index = json.loads(p.read_text())
    if index.get("kind") != kind:
        raise ValueError(f"{p} is a {index.get('kind')!r} folder, not a {kind!r}")
    return index


class RenderedCollection(torch.utils.data.Dataset):
    """A rendered collection (``vmr.data.collection`` layout).

    Args:
        root: the collection folder.
        split: "train" | "val" | "test" | "all".
        load_mesh: also return the GT mesh (vertices, faces).
        assets: keep only these asset names (default all).
    """

    def __init__(self, root, split: str = "train", load_mesh: bool = False, assets: list[str] | None = None):
        self.root = Path(root)
        self.index = _read_index(self.root, "collection")
        if split not in SPLITS + ("all",):
            raise ValueError(f"split={split!r}: expected one of {SPLITS + ('all',)}")
        self.samples = [s for s in self.index["samples"] if split == "all" or s["split"] == split]
        if assets is not None:
            self.samples = [s for s in self.samples if s["asset"] in set(assets)]
        self.split, self.load_mesh = split, load_mesh

    def __len__(self) -> int:
        return len(self.samples)

    @property
    def keypoint_names(self) -> list[str]:
        a = next(iter(self.index["assets"].values()), {})
        return a.get("keypoint_names", [])

    def __getitem__(self, i: int) -> dict:
        s = self.samples[i]
        stem = self.root / "samples" / s["id"]
        meta = json.loads(Path(f"{stem}.json").read_text())
        item = {
            "image": _image(f"{stem}.rgb.png"), "mask": _mask(f"{stem}.mask.png"),
            "keypoints": _keypoints(meta["keypoints"]), "camera": _camera(meta["camera"]),
            "crop": meta["camera"]["crop"], "id": s["id"], "asset": s["asset"], "split": s["split"],
            "frame_time": float(meta["frame_time"]),
        }  # fmt: skip
        if self.load_mesh:
            with np.load(f"{stem}.mesh.npz") as z:
                item["vertices"] = torch.from_numpy(z["vertices"])
                item["faces"] = torch.from_numpy(z["faces"].astype(np.int64))
        return item


class RenderedVideo(torch.utils.data.Dataset):
    """A ground-truth video (``vmr.data.video`` layout), one frame per item."""

    def __init__(self, root, load_mesh: bool = False):
        self.root = Path(root)
        self.index = _read_index(self.root, "video")
        self.frames = json.loads((self.root / "annotations.json").read_text())["frames"]
        self.load_mesh = load_mesh
        self._mesh = None

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def eval_frames(self) -> list[int]:
        return list(self.index["eval_frames"])

    def meshes(self) -> tuple[np.ndarray, np.ndarray]:
        """All GT meshes: vertices (N, V, 3) float32 world, faces (F, 3) int64."""
        if self._mesh is None:
            with np.load(self.root / "meshes.npz") as z:
                self._mesh = (z["vertices"], z["faces"].astype(np.int64))
        return self._mesh

    def __getitem__(self, i: int) -> dict:
        a = self.frames[i]
        item = {
            "image": _image(self.root / "frames" / f"{i:05d}.png"), "mask": _mask(self.root / "masks" / f"{i:05d}.png"),
            "keypoints": _keypoints(a["keypoints"]), "camera": _camera(a["camera"]), "crop": a["camera"]["crop"],
            "frame_index": i, "frame_time": float(a["frame_time"]), "asset": self.index["asset"],
        }  # fmt: skip
        if self.load_mesh:
            v, f = self.meshes()
            item["vertices"] = torch.from_numpy(v[i])
            item["faces"] = torch.from_numpy(f)
        return item

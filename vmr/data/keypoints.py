"""Semantic keypoints as vertex indices, fixed per topology in ``keypoints.json``.

One ordered name list per category (``KEYPOINT_NAMES``); each topology maps names to vertex
indices of its rest mesh (the vertex order the loaders produce), -1 where the animal has no
such point. Left / right are the animal's own sides: in the project frame (+y up, head +z)
its left is +x. The indices were picked once by ``vmr.data.keypoints_tool`` (extreme vertices
within regions, symmetric pairs by mirrored x) and checked by eye in ``docs/keypoints.png``;
they are data, never recomputed at run time.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from vmr.data.types import AnimatedMesh

KEYPOINTS_FILE = Path(__file__).with_name("keypoints.json")

KEYPOINT_NAMES: dict[str, list[str]] = {
    "bird": [
        "beak",
        "left_eye",
        "right_eye",
        "crown",
        "neck",
        "back",
        "belly",
        "left_wing_mid",
        "right_wing_mid",
        "left_wing_tip",
        "right_wing_tip",
        "tail",
        "left_foot",
        "right_foot",
    ],
    "quadruped": [
        "nose",
        "left_eye",
        "right_eye",
        "left_ear",
        "right_ear",
        "withers",
        "chest",
        "belly",
        "tail_base",
        "tail_tip",
        "left_front_foot",
        "right_front_foot",
        "left_back_foot",
        "right_back_foot",
    ],
}


#: Index pairs to swap under a left-right mirror (x -> -x), per category (for flip augmentation).
def flip_permutation(category: str) -> np.ndarray:
    """(K,) int64 permutation p such that keypoint k of a mirrored mesh is keypoint p[k] of the original."""
    names = KEYPOINT_NAMES[category]
    idx = {n: i for i, n in enumerate(names)}

    def swap(n: str) -> str:
        if "left" in n:
            return n.replace("left", "right")
        if "right" in n:
            return n.replace("right", "left")
        return n

    return np.array([idx[swap(n)] for n in names], dtype=np.int64)


@lru_cache(maxsize=1)
def _table() -> dict:
    with open(KEYPOINTS_FILE) as fh:
        return json.load(fh)


def keypoint_table() -> dict:
    """The parsed ``keypoints.json``: {"topologies": {topology: {"category", "num_vertices", "keypoints"}}}."""
    return _table()


def keypoints_for_topology(topology: str, category: str | None = None) -> tuple[list[str], np.ndarray]:
    """(names, indices (K,) int64, -1 for missing) of a topology; unknown topology -> all -1.

    ``category`` picks the name list when the topology is not in the table.
    """
    topo = _table()["topologies"].get(topology)
    cat = topo["category"] if topo else category
    if cat not in KEYPOINT_NAMES:
        return [], np.zeros(0, dtype=np.int64)
    names = KEYPOINT_NAMES[cat]
    kp = topo["keypoints"] if topo else {}
    return list(names), np.array([int(kp.get(n, -1)) for n in names], dtype=np.int64)


def keypoints_for(mesh: AnimatedMesh) -> tuple[list[str], np.ndarray]:
    """Keypoint names of the mesh's category and their vertex indices.

    Returns:
        names: the category's ordered list (``KEYPOINT_NAMES[mesh.category]``; empty for a
            category without keypoints, e.g. "other").
        indices: (K,) int64 vertex indices into ``mesh.vertices`` / ``mesh.frame(t)``; -1 where
            the topology lacks the point. Concretely ``mesh.frame(t)[indices[k]]`` is the 3D
            position of ``names[k]`` at time t (when indices[k] >= 0).

    Raises:
        ValueError: the table's vertex count for the topology differs from the mesh's (the
            loader's vertex order changed, so the indices would point at the wrong vertices).
    """
    if mesh.category not in KEYPOINT_NAMES:
        return [], np.zeros(0, dtype=np.int64)
    topo = _table()["topologies"].get(mesh.topology)
    if topo is None and "keypoints" in mesh.meta:  # procedural meshes carry their own
        names = KEYPOINT_NAMES[mesh.category]
        return list(names), np.array([int(mesh.meta["keypoints"].get(n, -1)) for n in names], dtype=np.int64)
    if topo is not None and int(topo["num_vertices"]) != len(mesh.vertices):
        raise ValueError(
            f"keypoints.json topology {mesh.topology!r} has {topo['num_vertices']} vertices, "
            f"mesh {mesh.name!r} has {len(mesh.vertices)}"
        )
    return keypoints_for_topology(mesh.topology, mesh.category)

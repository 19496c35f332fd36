"""Asset registry: ``load_asset("ro_me/flamingo")``, ``list_assets()``.

Names are ``family/asset`` (case-insensitive); a path to a file works too. Families, their
folders under the data root, and the rotation into the project frame (+y up, head toward +z):

    family       folder                         loader             category     to project frame
    ro_me/       ro_me_animals/<name>.json      three.js JSON v2   bird/quad.   identity (authored +y up, head +z)
    glb/         threejs_glb/<Name>.glb         glTF morph         bird/quad.   identity (same artwork as ro_me)
    quaternius/  quaternius_animals/<Name>.glb  glTF skin+clips    quadruped    identity (Blender export, head +z)
    cow          cow_mesh/cow.obj               trimesh, UV tex    quadruped    180 deg about y (Spot looks toward -z)
    bunny        stanford_bunny_35947.ply       trimesh            other        +90 deg about y (nose toward -x)
    procedural/  (none: built in code)          procedural         bird/quad.   built in the project frame

The procedural assets (:data:`PROCEDURAL`) are ``procedural/bird`` (category "bird", topology
``procedural_bird``) and ``procedural/quadruped`` (category "quadruped", topology
``procedural_quadruped``: a walking quadruped, dog / pig to horse / deer proportions) and
``procedural/wader`` (category "bird", topology ``procedural_bird``: the bird's long-necked,
long-legged build in flight, flamingo / heron / stork proportions).

Procedural seeds: ``procedural/bird@N`` (N a non-negative decimal integer) is the procedural
bird of seed N, a different identity (proportions, colours, flap amplitude) with the same
topology, so the ``procedural_bird`` keypoints of ``keypoints.json`` apply to every seed; the
same holds for ``procedural/quadruped@N`` and ``procedural_quadruped``.
``procedural/bird`` without a suffix is seed 0 (or the ``seed=`` keyword of :func:`load_asset`).
Seed 0 (:data:`DEMO_SEED`) is reserved for ``vmr demo``, which renders "the embedded procedural
bird with a seed no training collection used": training collections use
:data:`TRAINING_SEEDS` (1..8, the ``procedural_birds``, ``procedural_quadrupeds`` and ``procedural_waders`` groups of
:func:`vmr.data.collection.asset_groups`) or other seeds >= 1. ``--assets`` also accepts a
range, ``procedural/bird@1..8`` (both ends included; see :func:`expand_seed_range`). A held-out
seed is named by its bare name with the suffix (``--hold-out bird@3``, ``--hold-out quadruped@3``:
the bird and the quadruped of one seed are different identities).

Raw units are kept (ro_me: ~10-300 units, Quaternius: ~5 units, cow: ~2, bunny: ~0.15);
call :func:`vmr.data.assets.normalize` for a unit-radius, centred copy.

Data root: :func:`vmr.data.data_root.resolve_data_root` (the ``data_root`` argument, else the
``VMR_DATA`` environment variable, else ``../shared/data`` next to the project).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vmr.data.assets import reorient, rotation_matrix
from vmr.data.data_root import resolve_data_root  # also importable from here, as before
from vmr.data.types import AnimatedMesh

RO_ME_BIRDS = ("eagle", "hummingbird", "owl", "raven", "vulture")
RO_ME_QUADRUPEDS = (
    "horse",
    "cow",
    "deer",
    "wolf",
    "fox",
    "retreiver",
    "bearBlack",
    "panther",
    "mountainlion",
    "rabbit",
    "raccoon",
    "chowchow",
)
RO_ME_OWN = {
    "flamingo": ("bird", "ro_me_flamingo"),
    "goat": ("quadruped", "ro_me_goat"),
    "elk": ("quadruped", "ro_me_elk"),
}
GLB = {"Flamingo": ("bird", "glb_flamingo", "linear"), "Horse": ("quadruped", "glb_horse", "srgb")}
QUATERNIUS = ("Cow", "Deer", "Fox", "Horse", "Wolf")
#: Procedural kinds -> (category, topology); a wader is a bird build with the bird's topology.
PROCEDURAL_KINDS = {"bird": ("bird", "procedural_bird"), "quadruped": ("quadruped", "procedural_quadruped"),
                    "wader": ("bird", "procedural_bird")}  # fmt: skip
PROCEDURAL = tuple(PROCEDURAL_KINDS)

#: ``procedural/bird@7``: the separator between a procedural asset's name and its seed.
SEED_SEPARATOR = "@"
#: The procedural bird seed ``vmr demo`` renders; training collections leave it out.
DEMO_SEED = 0
#: The procedural seeds of the ``procedural_birds`` / ``_quadrupeds`` / ``_waders`` training groups (distinct identities).
TRAINING_SEEDS = tuple(range(1, 9))

#: Rotation into the project frame, per family (None = identity). See the module docstring.
FAMILY_ROTATION = {
    "ro_me": None,
    "glb": None,
    "quaternius": None,
    "cow": rotation_matrix("y", 180.0),
    "bunny": rotation_matrix("y", 90.0),
}


def _builtin() -> list[str]:
    return [f"procedural/{p}" for p in PROCEDURAL]


def _catalogue() -> dict[str, dict]:
    """Canonical name -> {path (relative to root), loader, category, topology, family, ...}."""
    cat: dict[str, dict] = {}
    for n in RO_ME_BIRDS + RO_ME_QUADRUPEDS + tuple(RO_ME_OWN):
        if n in RO_ME_OWN:
            c, topo = RO_ME_OWN[n]
        else:
            c, topo = ("bird", "ro_me_bird") if n in RO_ME_BIRDS else ("quadruped", "ro_me_quadruped")
        cat[f"ro_me/{n}"] = dict(
            path=f"ro_me_animals/{n}.json", loader="threejs", category=c, topology=topo, family="ro_me", stem=n
        )
    for n, (c, topo, cs) in GLB.items():
        cat[f"glb/{n}"] = dict(
            path=f"threejs_glb/{n}.glb",
            loader="morph",
            category=c,
            topology=topo,
            family="glb",
            stem=n,
            color0_space=cs,
        )
    for n in QUATERNIUS:
        cat[f"quaternius/{n}"] = dict(
            path=f"quaternius_animals/{n}.glb",
            loader="skin",
            category="quadruped",
            topology=f"quaternius_{n.lower()}",
            family="quaternius",
            stem=n,
        )
    cat["cow"] = dict(
        path="cow_mesh/cow.obj", loader="static", category="quadruped", topology="spot_cow", family="cow", stem="cow"
    )
    cat["bunny"] = dict(
        path="stanford_bunny_35947.ply",
        loader="static",
        category="other",
        topology="stanford_bunny",
        family="bunny",
        stem="bunny",
    )
    for n, (category, topology) in PROCEDURAL_KINDS.items():
        cat[f"procedural/{n}"] = dict(
            path=None, loader="procedural", category=category, topology=topology, family="procedural", stem=n
        )
    return cat


def procedural_name(kind: str, seed: int) -> str:
    """Registry name of a procedural asset of one seed: ("bird", 7) -> "procedural/bird@7",
    ("bird", 0) -> "procedural/bird" (seed 0 is the unsuffixed name)."""
    if kind not in PROCEDURAL:
        raise ValueError(f"kind={kind!r}: expected one of the procedural assets {PROCEDURAL}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed={seed!r}: expected a non-negative integer")
    return f"procedural/{kind}" if seed == 0 else f"procedural/{kind}{SEED_SEPARATOR}{int(seed)}"


def split_seed(name: str) -> tuple[str, int | None]:
    """"procedural/bird@7" -> ("procedural/bird", 7); a name without the suffix -> (name, None).

    Raises:
        ValueError: the suffix is not a non-negative decimal integer (e.g. "bird@x", "bird@-1").
    """
    base, sep, tail = str(name).strip().rpartition(SEED_SEPARATOR)
    if not sep:
        return str(name).strip(), None
    if not tail.isdecimal():
        raise ValueError(f"asset {name!r}: the seed after {SEED_SEPARATOR!r} must be a non-negative integer")
    return base, int(tail)


def expand_seed_range(name: str) -> list[str]:
    """"procedural/bird@1..3" (or "@1..@3") -> ["procedural/bird@1", "procedural/bird@2",
    "procedural/bird@3"] (both ends included); a name without a range -> [name].

    Raises:
        ValueError: malformed or empty range (e.g. "bird@3..1", "bird@1..x").
    """
    name = str(name).strip()
    at = name.find(SEED_SEPARATOR)
    if at < 0 or ".." not in name[at:]:
        return [name]
    lo, _, hi = name[at + 1 :].partition("..")
    hi = hi.removeprefix(SEED_SEPARATOR)
    if not (lo.isdecimal() and hi.isdecimal()) or int(lo) > int(hi):
        raise ValueError(f"asset {name!r}: a seed range is {SEED_SEPARATOR}A..B with integers 0 <= A <= B")
    return [f"{name[:at]}{SEED_SEPARATOR}{k}" for k in range(int(lo), int(hi) + 1)]


def list_assets(data_root: str | Path | None = None, available_only: bool = True) -> list[str]:
    """Names ``load_asset`` accepts (procedural assets once, without a seed suffix; every
    ``procedural/bird@N`` / ``procedural/quadruped@N`` is accepted too).

    Args:
        data_root: data folder (default as :func:`resolve_data_root`).
        available_only: list only assets whose files exist (procedural ones always exist).
    """
    cat = _catalogue()
    if not available_only:
        return list(cat)
    root = resolve_data_root(data_root, must_exist=False)
    return [k for k, e in cat.items() if e["path"] is None or (root / e["path"]).is_file()]


def _lookup(name: str) -> tuple[str, dict, str | None]:
    """(canonical name, entry, clip suffix) for 'family/asset[/clip]' (case-insensitive)."""
    cat = _catalogue()
    low = {k.lower(): k for k in cat}
    key = name.strip().lower()
    if key in low:
        return low[key], cat[low[key]], None
    head, _, tail = key.rpartition("/")
    if head in low and cat[low[head]]["loader"] in ("skin",):
        return low[head], cat[low[head]], tail
    aliases = {k.split("/")[-1].lower(): k for k in cat}  # bare "flamingo" -> first family with it
    if key in aliases:
        return aliases[key], cat[aliases[key]], None
    raise KeyError(f"unknown asset {name!r}; known: {sorted(cat)} (or pass a file path)")


def load_asset(name_or_path: str | Path, data_root: str | Path | None = None, **kwargs) -> AnimatedMesh:
    """Load an asset by registry name or file path, in the project frame (+y up, head +z).

    Args:
        name_or_path: e.g. "ro_me/flamingo", "glb/Horse", "quaternius/Fox", "quaternius/Fox/Gallop",
            "cow", "bunny", "procedural/bird", "procedural/bird@7" (seed 7), "procedural/quadruped@3"; or a
            path to a .json / .glb / .obj / .ply file.
        data_root: data folder (default: $VMR_DATA, else ../shared/data next to the repo).
        **kwargs: passed to the loader: ``clip`` (quaternius, default "Walk"), ``animation`` (glb),
            ``seed`` / ``num_frames`` (procedural; ``seed`` may instead be the name's ``@N``).

    Returns:
        AnimatedMesh in raw units; ``meta["asset"]`` is the canonical name (procedural:
        :func:`procedural_name` of the seed used).

    Raises:
        KeyError: unknown name (the message lists the known ones).
        ValueError: a seed suffix on a non-procedural asset, a malformed one, or one that
            contradicts ``seed=``.
        FileNotFoundError: data root or asset file missing (the message says where it looked).
    """
    p = Path(str(name_or_path))
    if p.suffix.lower() in (".json", ".glb", ".gltf", ".obj", ".ply", ".stl", ".off") and p.is_file():
        return _load_path(p, **kwargs)
    base, seed = split_seed(str(name_or_path))
    canon, e, clip = _lookup(base)
    if e["loader"] == "procedural":
        from vmr.data import procedural

        if seed is not None:
            if kwargs.get("seed", seed) != seed:
                raise ValueError(f"asset {name_or_path!r} names seed {seed} but seed={kwargs['seed']!r} was passed")
            kwargs["seed"] = seed
        mesh = procedural.BUILDERS[e["stem"]](**kwargs)
        mesh.meta["asset"] = procedural_name(e["stem"], mesh.meta["seed"])
        return mesh
    if seed is not None:
        raise ValueError(f"asset {name_or_path!r}: a {SEED_SEPARATOR}seed suffix is only for procedural assets "
                         f"({_builtin()})")
    root = resolve_data_root(data_root, hint=f"Built-in assets that need no files: {_builtin()}")
    path = root / e["path"]
    if not path.is_file():
        raise FileNotFoundError(f"asset {canon!r} expects {path}, which does not exist (data root {root}; "
                                f"pass --data-root or set VMR_DATA to another folder)")
    common = dict(name=e["stem"], category=e["category"], topology=e["topology"])
    if e["loader"] == "threejs":
        from vmr.data.threejs import load_threejs_json

        mesh = load_threejs_json(path, **common)
    elif e["loader"] == "morph":
        from vmr.data.gltf import load_gltf_morph

        mesh = load_gltf_morph(path, color0_space=e["color0_space"], **common, **kwargs)
    elif e["loader"] == "skin":
        from vmr.data.gltf import load_gltf_skinned

        if clip is not None:
            kwargs.setdefault("clip", clip)
        mesh = load_gltf_skinned(path, **common, **kwargs)
    else:
        from vmr.data.static import load_static

        mesh = load_static(path, **common)
    mesh = reorient(mesh, FAMILY_ROTATION.get(e["family"]), note=f"{e['family']} -> +y up, head +z")
    mesh.meta["asset"] = canon
    mesh.meta["family"] = e["family"]
    return mesh


def _load_path(p: Path, **kwargs) -> AnimatedMesh:
    """A file outside the catalogue: pick the loader by extension (orientation left as is)."""
    suf = p.suffix.lower()
    if suf == ".json":
        from vmr.data.threejs import load_threejs_json

        return load_threejs_json(p)
    if suf in (".glb", ".gltf"):
        import pygltflib

        from vmr.data import gltf

        g = pygltflib.GLTF2().load(str(p))
        if g.skins and g.animations:
            return gltf.load_gltf_skinned(p, **kwargs)
        has_targets = any(pr.targets for m in g.meshes for pr in m.primitives)
        if has_targets and g.animations:
            return gltf.load_gltf_morph(p, **kwargs)
    from vmr.data.static import load_static

    return load_static(p)

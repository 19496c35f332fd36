"""Camera initialisation: orthographic structure from motion over a collection's 2-D keypoints.

CMR (Kanazawa et al., ECCV 2018) initialises its cameras and template from a rigid
factorisation of the annotated keypoints. This module does the same in the renderer's NDC
(x right, y up; ``renderers.cameras``), in four small steps:

1. Measurements. Keypoints (N, K, 2) NDC with visibility (N, K); with the category's flip
   permutation p each image also gives a mirrored copy ``x' = (-x_{p[k]}, y_{p[k]})``, the image
   of the same (left-right symmetric) animal seen by the camera D R M (D = M = diag(-1, 1, 1)),
   so the copies tie the shape to its mirror. Images with fewer than ``min_visible`` visible
   keypoints are left out (their cameras are undetermined: ``valid`` is False).
2. Affine factorisation with missing data (after Marques & Costeira): the (2N, K) measurement
   matrix W ~ L + t 1^T with rank(L) = 3. Missing entries start at their row's mean and are
   replaced, until they stop moving, by the rank-3-plus-offset fit of the completed matrix
   (each pass lowers the error on the visible entries).
3. Metric upgrade: the affine cameras M_hat (2N, 3) become M_hat Q with each camera's two rows
   orthogonal and of equal length; G = Q Q^T solves a homogeneous linear system (6 unknowns).
   Each camera is then a scale s_i and a rotation R_i (rows r1, r2 from the polar factor of its
   2 x 3 block, r3 = r1 x r2). Rounds of alternation on the visible entries only then refine
   the weak-perspective fit: the shape by linear least squares; each camera by the better of
   an affine fit projected onto scale x rotation and its current value, then a few
   depth-filling Procrustes rounds (each a descent step).
4. Canonical alignment (:func:`align_to_canonical`): rotate so that +x runs from right to left
   keypoints (mean over the left/right pairs), +z from tail to head, +y = z x x; then reflect
   y -> -y if the back lies below the belly. That reflection is exactly orthography's depth
   ambiguity (the shape mirrored and every camera mirrored in depth give the same images), so
   the rule picks the true one of the two solutions. Rules per category (:data:`ALIGNMENT_RULES`)
   name the keypoints (``vmr.data.keypoints.KEYPOINT_NAMES``); left/right pairs are the names
   ``left_*`` / ``right_*``.

Camera convention (that of ``renderers.cameras.weak_perspective``): image i sees a canonical
point X at ``s_i (R_i X)[:2] + t_i`` in NDC, and its depth is ``z_offset - (R_i X)_z`` (larger
(R X)_z is nearer), R_i proper (det +1), so the image is never mirrored. The 3-D keypoints are
centred on their centroid and scaled so that their largest distance from it is ``radius``.

Gauge: orthographic SfM recovers cameras and shape up to one global rotation (fixed by the
alignment) and the depth reflection above; :func:`camera_errors` can compare up to the best
global rotation and scale. Renderer (ground-truth) cameras are for reporting only, never input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from renderers import checks
from renderers.cameras import WeakPerspectiveCamera, matrix_to_quaternion, mirror_keypoints, quaternion_to_matrix

_RIDGE = 1e-6  # pull of the refinement's normal equations toward the current value (NDC^2 units);
# it only decides the under-determined case of a keypoint seen in one view
_CAMERA_ROUNDS = 3  # depth-fill + Procrustes rounds per camera step of the refinement


@dataclass(frozen=True)
class SfmSettings:
    """Knobs of :func:`orthographic_sfm`.

    impute_iterations: the most completion passes of step 2.
    impute_tolerance: stop when no imputed entry moves more than this (NDC) in a pass.
    refine_iterations: rounds of the weak-perspective alternation of step 3 (0: none).
    restarts: random metric upgrades tried besides the two deterministic ones (0: none).
    min_visible: images with fewer visible keypoints are left out (a weak-perspective camera
        has 6 degrees of freedom; 3 points leave a two-fold ambiguity).
    radius: the 3-D keypoints' largest distance from their centroid.
    """

    impute_iterations: int = 200
    impute_tolerance: float = 1e-8
    refine_iterations: int = 30
    restarts: int = 4
    min_visible: int = 4
    radius: float = 1.0

    def __post_init__(self):
        for name, low in (("impute_iterations", 1), ("refine_iterations", 0), ("restarts", 0), ("min_visible", 3)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise ValueError(f"SfmSettings.{name}={v!r}: expected an int >= {low}")
        for name in ("impute_tolerance", "radius"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"SfmSettings.{name}={v!r}: expected a finite number > 0")


@dataclass(frozen=True)
class SfmResult:
    """Cameras and 3-D keypoints of a collection.

    camera: weak-perspective cameras of the N input images (scale (N,), translation (N, 2) NDC,
        quaternion (N, 4) w, x, y, z); concretely image i sees keypoint k at
        ``camera.transform(keypoints[None].expand(N, K, 3))[i, k, :2]``.
    keypoints: (K, 3) 3-D keypoints (centroid at the origin, largest radius ``settings.radius``).
    valid: (N,) bool, False for images left out (fewer than ``min_visible`` visible keypoints);
        their cameras are the identity rotation, the median scale and the visible keypoints' mean.
    residual: RMS distance (NDC) between visible keypoints of valid images (and their mirrored
        copies) and their reprojection.
    iterations: completion passes run in step 2.
    aligned: True once :func:`align_to_canonical` has run.
    """

    camera: WeakPerspectiveCamera
    keypoints: torch.Tensor
    valid: torch.Tensor
    residual: float
    iterations: int
    aligned: bool = False

    @property
    def rotation(self) -> torch.Tensor:
        """(N, 3, 3) rotation matrices of the cameras."""
        return quaternion_to_matrix(self.camera.quaternion)


@dataclass(frozen=True)
class AlignmentRule:
    """Keypoint names that fix a category's canonical frame (+y up, head toward +z, symmetry plane x = 0).

    head / tail: +z runs from tail to head. back / belly: the back must lie above (+y) the belly.
    Left/right pairs (for +x, from right to left) are all names ``left_<part>`` with a
    ``right_<part>``.
    """

    head: str
    tail: str
    back: str
    belly: str


#: One rule per category of ``vmr.data.keypoints.KEYPOINT_NAMES``.
ALIGNMENT_RULES: dict[str, AlignmentRule] = {
    "bird": AlignmentRule(head="beak", tail="tail", back="back", belly="belly"),
    "quadruped": AlignmentRule(head="nose", tail="tail_base", back="withers", belly="belly"),
}


# ----------------------------------------------------------------------------------------------
# inputs


def _as_tensor(x, name: str) -> torch.Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    return checks.check_tensor(x, name)


def _check_observations(keypoints, visible) -> tuple[torch.Tensor, torch.Tensor, torch.dtype]:
    """keypoints (N, K, 2) float, visible (N, K) bool (or 0/1) -> float64 keypoints (hidden 0), bool visible, dtype."""
    keypoints, visible = _as_tensor(keypoints, "keypoints"), _as_tensor(visible, "visible")
    checks.check_float(keypoints, "keypoints")
    dims = checks.check_shape(keypoints, "keypoints", ("N", "K", 2))
    checks.check_shape(visible, "visible", ("N", "K"), dims)
    checks.check_nonempty(dims, "keypoints", "N", "K")
    if visible.dtype != torch.bool:
        if visible.dtype.is_floating_point and not bool(((visible == 0) | (visible == 1)).all()):
            raise ValueError("visible: expected bool or 0/1 values")
        visible = visible != 0
    visible = visible.to(keypoints.device)
    # hidden keypoints may hold anything (NaN included); only visible ones must be finite
    checks.check_finite(keypoints[visible], "keypoints (visible entries)")
    return torch.where(visible[..., None], keypoints, 0).double(), visible, keypoints.dtype


def mirrored_copies(keypoints: torch.Tensor, visible: torch.Tensor, flip_permutation) -> tuple[torch.Tensor, torch.Tensor]:
    """Append each image's mirror: (N, K, 2), (N, K) -> (2N, K, 2), (2N, K).

    Concretely out[N + i, k] = (-keypoints[i, p[k], 0], keypoints[i, p[k], 1]) and
    out_visible[N + i, k] = visible[i, p[k]] (``renderers.cameras.mirror_keypoints``), with
    p = flip_permutation (K,) an involution (``vmr.data.keypoints.flip_permutation``).
    """
    k = keypoints.shape[1]
    p = torch.as_tensor(flip_permutation, device=keypoints.device)
    if p.shape != (k,) or p.dtype.is_floating_point or p.dtype == torch.bool:
        raise ValueError(f"flip_permutation: expected (K,) = ({k},) integers, got {tuple(p.shape)} {p.dtype}")
    p = p.long()
    if not torch.equal(torch.sort(p).values, torch.arange(k, device=p.device)) or not torch.equal(
        p[p], torch.arange(k, device=p.device)
    ):
        raise ValueError(f"flip_permutation: expected a mirror, an involution of range({k}) (p[p[k]] == k), "
                         f"got {p.tolist()}")  # fmt: skip
    both = torch.cat((keypoints, visible[..., None].to(keypoints.dtype)), dim=-1)
    mirror = mirror_keypoints(both, p)
    return torch.cat((keypoints, mirror[..., :2])), torch.cat((visible, mirror[..., 2] > 0.5))


# ----------------------------------------------------------------------------------------------
# step 2: affine factorisation with missing data


def _rank3_fit(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """w (2N, K) -> offsets t (2N, 1), affine cameras m (2N, 3), shape basis v (3, K), w ~ m v + t.

    The best rank-3-plus-row-offset fit: row means, then the top three right singular vectors
    of the centred matrix (from its K x K Gram matrix; v's rows are orthonormal and sum to 0).
    """
    t = w.mean(dim=1, keepdim=True)
    c = w - t
    _, vecs = torch.linalg.eigh(c.T @ c)  # ascending eigenvalues
    v = vecs[:, -3:].T.flip(0)
    return t, c @ v.T, v


def affine_factorization(w: torch.Tensor, observed: torch.Tensor, settings: SfmSettings):
    """Complete and factorise a measurement matrix with missing entries.

    Args:
        w: (2N, K) float64 rows (x_i, y_i) per image; entries where ``observed`` is False are ignored.
        observed: (2N, K) bool.

    Returns:
        t (2N, 1), m (2N, 3), v (3, K) with w[observed] ~ (m v + t)[observed], and the number of passes.
    """
    counts = observed.sum(dim=1, keepdim=True)
    fill = (w * observed).sum(dim=1, keepdim=True) / counts.clamp(min=1)
    w = torch.where(observed, w, fill)
    passes = 0
    while passes < settings.impute_iterations:
        passes += 1
        t, m, v = _rank3_fit(w)
        new = torch.where(observed, w, m @ v + t)
        moved = float((new - w).abs().max())
        w = new
        if moved <= settings.impute_tolerance:
            break
    t, m, v = _rank3_fit(w)
    return t, m, v, passes


# ----------------------------------------------------------------------------------------------
# step 3: metric upgrade and weak-perspective refinement


def _sym_coefficients(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(n, 3), (n, 3) -> (n, 6): coefficients of a^T G b in G's entries (g11, g12, g13, g22, g23, g33)."""
    return torch.stack(
        (a[:, 0] * b[:, 0], a[:, 0] * b[:, 1] + a[:, 1] * b[:, 0], a[:, 0] * b[:, 2] + a[:, 2] * b[:, 0],
         a[:, 1] * b[:, 1], a[:, 1] * b[:, 2] + a[:, 2] * b[:, 1], a[:, 2] * b[:, 2]),
        dim=1,
    )  # fmt: skip


def metric_upgrade(m: torch.Tensor) -> torch.Tensor:
    """Affine cameras m (2N, 3) -> Q (3, 3) such that every camera block of m Q has orthogonal rows of equal norm.

    Solves the orthogonality and equal-norm constraints on G = Q Q^T in the least-squares
    sense (smallest right singular vector), makes G positive definite (sign, then eigenvalues
    clamped at 1e-9 of the largest) and factors it. Q is defined up to a rotation (the gauge).
    """
    a, b = m[0::2], m[1::2]
    rows = torch.cat((_sym_coefficients(a, b), _sym_coefficients(a, a) - _sym_coefficients(b, b)))
    g = torch.linalg.svd(rows, full_matrices=False).Vh[-1]
    idx = torch.tensor([[0, 1, 2], [1, 3, 4], [2, 4, 5]], device=m.device)
    gm = g[idx]
    if float(torch.trace(gm)) < 0:
        gm = -gm
    vals, vecs = torch.linalg.eigh(gm)
    vals = vals.clamp(min=float(vals.max()) * 1e-9)
    return vecs * vals.sqrt()


def _scaled_rotations(a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """2 x 3 camera blocks a (N, 2, 3) -> scales (N,) and rotations (N, 3, 3) with s (R)[:2] nearest a.

    The polar factor U V^T of a = U S V^T gives the two orthonormal rows; s is the mean singular
    value; the third row r1 x r2 makes R proper.
    """
    u, sv, vh = torch.linalg.svd(a, full_matrices=False)
    r12 = u @ vh
    r3 = torch.linalg.cross(r12[:, 0], r12[:, 1], dim=-1)
    return sv.mean(dim=1), torch.cat((r12, r3[:, None]), dim=1)


def _errors(x, vis, scale, rot, trans, shape) -> torch.Tensor:
    """(N,) sum over visible k of |x_ik - (s_i (R_i X_k)[:2] + t_i)|^2; x (N, K, 2), vis (N, K), shape (K, 3)."""
    proj = scale[:, None, None] * torch.einsum("nij,kj->nki", rot[:, :2], shape) + trans[:, None]
    return (((proj - x) ** 2).sum(-1) * vis).sum(1)


def _residual(x, vis, scale, rot, trans, shape) -> torch.Tensor:
    """RMS over visible entries of the reprojection distance (NDC)."""
    return (_errors(x, vis, scale, rot, trans, shape).sum() / vis.sum().clamp(min=1)).sqrt()


def _solve_shape(x, vis, scale, rot, trans, shape) -> torch.Tensor:
    """Least-squares 3-D keypoints (K, 3) given the cameras, from visible entries only."""
    a = scale[:, None, None] * rot[:, :2]  # (N, 2, 3)
    w = vis.double()
    h = torch.einsum("nk,nji,njl->kil", w, a, a) + _RIDGE * torch.eye(3, dtype=x.dtype, device=x.device)
    rhs = torch.einsum("nk,nji,nkj->ki", w, a, x - trans[:, None]) + _RIDGE * shape
    return torch.linalg.solve(h, rhs)


def _affine_cameras(x, vis, scale, rot, trans, shape):
    """Per camera the affine fit [A | t] of its visible entries, A projected onto scale x rotation.

    Exact when the data are (noise-free), a fast first guess otherwise.
    """
    w = vis.double()
    xh = torch.cat((shape, shape.new_ones(shape.shape[0], 1)), dim=1)  # (K, 4)
    cur = torch.cat((scale[:, None, None] * rot[:, :2], trans[:, :, None]), dim=2)  # (N, 2, 4)
    h = torch.einsum("nk,ki,kj->nij", w, xh, xh) + _RIDGE * torch.eye(4, dtype=x.dtype, device=x.device)
    rhs = torch.einsum("nk,ki,nkc->nic", w, xh, x) + _RIDGE * cur.transpose(1, 2)
    p = torch.linalg.solve(h, rhs).transpose(1, 2)  # (N, 2, 4)
    scale, rot = _scaled_rotations(p[:, :, :3])
    proj = scale[:, None, None] * torch.einsum("nij,kj->nki", rot[:, :2], shape)
    trans = ((x - proj) * w[..., None]).sum(1) / w.sum(1, keepdim=True).clamp(min=1)
    return scale, rot, trans


def _procrustes_cameras(x, vis, scale, rot, trans, shape, rounds: int = _CAMERA_ROUNDS):
    """Per camera, a descent on its visible entries' error over (s, R, t) with the shape fixed.

    Each round fills in the unseen depth row with the current camera's, z_k = s (R X_k)_z, which
    zeroes the depth part of ||[x_k; z_k] - s R X_k - [t; .]||^2, then solves that 3-D similarity
    exactly (weighted Procrustes with scale: R = U D V^T from the cross-covariance, D the
    determinant fix). Neither step raises the 2-D error, so the rounds never do.
    """
    w = vis.double()[..., None]  # (N, K, 1)
    count = w.sum(1, keepdim=True)  # >= min_visible
    mean_x = (x * w).sum(1, keepdim=True) / count  # (N, 1, 2)
    mean_s = (shape[None] * w).sum(1, keepdim=True) / count  # (N, 1, 3)
    xc, sc = x - mean_x, (shape[None] - mean_s) * w  # weights folded into the shape side
    norm = (sc * (shape[None] - mean_s)).sum((1, 2))  # (N,) sum_k w_k |X_k - mean|^2
    for _ in range(rounds):
        depth = scale[:, None, None] * (sc @ rot[:, 2:].transpose(1, 2))  # (N, K, 1), hidden rows 0
        y = torch.cat((xc * w, depth), dim=2)  # (N, K, 3)
        u, sv, vh = torch.linalg.svd(y.transpose(1, 2) @ sc)  # sum_k w_k y_k X_k^T = U S V^T
        d = torch.ones_like(sv)
        d[:, 2] = torch.linalg.det(u @ vh)
        rot = u @ (d[..., None] * vh)
        scale = (d * sv).sum(1) / norm.clamp(min=1e-30)
    trans = mean_x[:, 0] - scale[:, None] * torch.einsum("nij,nj->ni", rot[:, :2], mean_s[:, 0])
    return scale, rot, trans


def _solve_cameras(x, vis, scale, rot, trans, shape):
    """Camera step: per camera the better of (current, affine guess), then Procrustes rounds."""
    guess = _affine_cameras(x, vis, scale, rot, trans, shape)
    better = _errors(x, vis, *guess, shape) < _errors(x, vis, scale, rot, trans, shape)
    scale, rot, trans = (torch.where(better.reshape(-1, *[1] * (a.dim() - 1)), g, a)
                         for g, a in zip(guess, (scale, rot, trans)))  # fmt: skip
    return _procrustes_cameras(x, vis, scale, rot, trans, shape)


def _refine(x, vis, scale, rot, trans, shape, iterations: int):
    """Alternate shape and camera solves; keep the state with the smallest visible residual."""
    best = (float(_residual(x, vis, scale, rot, trans, shape)), scale, rot, trans, shape)
    for _ in range(iterations):
        shape = _solve_shape(x, vis, scale, rot, trans, shape)
        centre = shape.mean(0)
        shape = shape - centre  # the origin stays at the keypoint centroid; t absorbs the shift
        trans = trans + scale[:, None] * (rot[:, :2] @ centre)
        scale, rot, trans = _solve_cameras(x, vis, scale, rot, trans, shape)
        res = float(_residual(x, vis, scale, rot, trans, shape))
        if res < best[0]:
            best = (res, scale, rot, trans, shape)
    return best


_FLAT = 1e-2  # a shape whose smallest principal extent is below this fraction of its largest is degenerate
_SUBSET_DROPS = 3  # subsets of images with >= K - d visible keypoints, d < _SUBSET_DROPS, also seed the search
_SCREEN = 8  # refinement rounds each candidate start gets before the best one is refined fully


def _initial_shapes(xs: torch.Tensor, vs: torch.Tensor, settings: SfmSettings):
    """Candidate 3-D keypoints (K, 3) (centroid 0) from affine factorisations of several image subsets.

    Subsets: all images, and those with at least K - d visible keypoints (d < ``_SUBSET_DROPS``;
    fewer entries to impute, so less pull toward a low-rank completion) when they hold >= 4
    images seeing every keypoint twice. Each factorisation gives two metric upgrades: the linear
    one (:func:`metric_upgrade`, which an indefinite G collapses toward rank 1) and
    Q = chol((m^T m)^-1), which makes the affine cameras' rows isotropic on average (always
    full rank), and ``restarts`` random ones Q exp(A) (A (3, 3) Gaussian of scale 0.7, a fixed seed,
    so results are reproducible). Yields (shape, completion passes).
    """
    k = vs.shape[1]
    counts = vs.sum(1)
    subsets = [torch.ones_like(counts, dtype=torch.bool)]
    for d in range(_SUBSET_DROPS):
        sub = counts >= k - d
        if 4 <= int(sub.sum()) < len(counts) and bool((vs[sub].sum(0) >= 2).all()):
            if not any(torch.equal(sub, s) for s in subsets):
                subsets.append(sub)
    for sub in subsets:
        w = xs[sub].permute(0, 2, 1).reshape(-1, k)
        _, m, v, passes = affine_factorization(w, vs[sub].repeat_interleave(2, dim=0), settings)
        iso = torch.linalg.cholesky(torch.linalg.inv(m.T @ m))
        for q in (metric_upgrade(m), iso):
            yield (torch.linalg.inv(q) @ v).T, passes
        if sub is not subsets[-1]:
            continue  # random restarts from the best-observed subset only (the last one)
        gen = torch.Generator().manual_seed(0)
        for _ in range(settings.restarts):
            a = torch.randn(3, 3, generator=gen, dtype=m.dtype).to(m.device)
            q = iso @ torch.linalg.matrix_exp(0.7 * a)
            yield (torch.linalg.inv(q) @ v).T, passes


def _flatness(shape: torch.Tensor) -> float:
    """Smallest over largest singular value of the centred (K, 3) shape (0 for a plane or a line)."""
    sv = torch.linalg.svdvals(shape - shape.mean(0))
    return float(sv[-1] / sv[0].clamp(min=1e-300))


def _best_start(xs: torch.Tensor, vs: torch.Tensor, settings: SfmSettings):
    """Refine every candidate of :func:`_initial_shapes` and keep the lowest-residual non-degenerate one.

    Every candidate gets ``_SCREEN`` refinement rounds; the best one the rest of ``refine_iterations``.

    Each candidate's cameras come from the shape alone (resection of every image, mirrored copies
    included), so a subset's factorisation seeds all cameras. Returns (residual, scale (M,),
    rot (M, 3, 3), trans (M, 2), shape (K, 3), completion passes of the full set).

    Raises:
        ValueError: every candidate collapses onto a plane or a line (``_FLAT``).
    """
    m_obs = xs.shape[0]
    eye = torch.eye(3, dtype=xs.dtype, device=xs.device).repeat(m_obs, 1, 1)
    best, flat, iterations = None, [], None
    screen = min(_SCREEN, settings.refine_iterations)
    for shape, passes in _initial_shapes(xs, vs, settings):
        iterations = passes if iterations is None else iterations
        shape = shape / shape.norm(dim=1).max().clamp(min=1e-300)
        cams = _solve_cameras(xs, vs, xs.new_ones(m_obs), eye, xs.new_zeros(m_obs, 2), shape)
        res, *state = _refine(xs, vs, *cams, shape, screen)
        ratio = _flatness(state[-1])
        if ratio < _FLAT:
            flat.append(ratio)
        elif best is None or res < best[0]:
            best = (res, *state)
    if best is not None and settings.refine_iterations > screen:
        best = _refine(xs, vs, *best[1:], settings.refine_iterations - screen)
    if best is None:
        raise ValueError(
            f"keypoints: every factorisation collapsed to a flat structure (smallest / largest extent "
            f"{max(flat):.2g} < {_FLAT}); the views do not determine a 3-D shape"
        )
    return (*best, iterations)


# ----------------------------------------------------------------------------------------------
# the whole factorisation


def orthographic_sfm(keypoints, visible, flip_permutation=None, settings: SfmSettings = SfmSettings()) -> SfmResult:
    """Weak-perspective cameras and 3-D keypoints of a collection, in the factorisation's own gauge.

    Args:
        keypoints: (N, K, 2) float NDC (x right, y up) of each image's keypoints.
        visible: (N, K) bool (or 0/1); hidden entries are ignored (may be anything).
        flip_permutation: (K,) int mirror permutation of the category (``vmr.data.keypoints.flip_permutation``)
            to add mirrored copies, or None for none.
        settings: :class:`SfmSettings`.

    Returns:
        :class:`SfmResult` (``aligned=False``): a global rotation and the depth reflection are
        still free; :func:`align_to_canonical` fixes both.

    Raises:
        ValueError: bad shapes / values, fewer than 4 keypoints or 2 valid images, or a keypoint
            visible in fewer than 2 valid images (mirrored copies included).
    """
    if not isinstance(settings, SfmSettings):
        raise TypeError(f"settings: expected SfmSettings, got {type(settings).__name__}")
    x, vis, dtype = _check_observations(keypoints, visible)
    n, k = vis.shape
    if k < 4:
        raise ValueError(f"keypoints: rigid factorisation needs at least 4 keypoints, got K={k}")
    valid = vis.sum(1) >= settings.min_visible
    if int(valid.sum()) < 2:
        raise ValueError(
            f"keypoints: only {int(valid.sum())} image(s) have >= min_visible={settings.min_visible} visible "
            "keypoints; SfM needs at least 2"
        )
    copies = 1
    xs, vs = x[valid], vis[valid]
    if flip_permutation is not None:
        xs, vs = mirrored_copies(xs, vs, flip_permutation)
        copies = 2
    seen = vs.sum(0)
    if bool((seen < 2).any()):
        bad = (seen < 2).nonzero().flatten().tolist()
        raise ValueError(
            f"keypoints: keypoint(s) {bad} visible in fewer than 2 of the valid images (mirrored copies included); "
            "drop them or add images"
        )
    res, scale, rot, trans, shape, iterations = _best_start(xs, vs, settings)
    radius = float(shape.norm(dim=1).max())
    shape, scale = shape * (settings.radius / radius), scale * (radius / settings.radius)
    n_valid = xs.shape[0] // copies
    # left-out images: identity rotation, the median scale, the visible keypoints' mean (or 0)
    all_scale = torch.full((n,), float(scale[:n_valid].median()), dtype=x.dtype, device=x.device)
    all_rot = torch.eye(3, dtype=x.dtype, device=x.device).repeat(n, 1, 1)
    all_trans = (x * vis[..., None]).sum(1) / vis.sum(1, keepdim=True).clamp(min=1)
    all_scale[valid], all_rot[valid], all_trans[valid] = scale[:n_valid], rot[:n_valid], trans[:n_valid]
    camera = WeakPerspectiveCamera(all_scale.to(dtype), all_trans.to(dtype), matrix_to_quaternion(all_rot).to(dtype))
    return SfmResult(camera, shape.to(dtype), valid, float(res), iterations)


# ----------------------------------------------------------------------------------------------
# step 4: canonical frame


def _index(names: list[str], wanted: list[str], category: str) -> list[int]:
    missing = [w for w in wanted if w not in names]
    if missing:
        raise ValueError(
            f"align_to_canonical: the {category!r} rule needs keypoints {missing}, which are not in keypoint_names "
            f"{list(names)}"
        )
    return [names.index(w) for w in wanted]


def left_right_pairs(names: list[str]) -> list[tuple[int, int]]:
    """(left index, right index) for every ``left_<part>`` name with a ``right_<part>``."""
    return [(i, names.index("right_" + n[5:])) for i, n in enumerate(names) if n.startswith("left_")
            and "right_" + n[5:] in names]  # fmt: skip


def canonical_transform(points: torch.Tensor, names: list[str], rule: AlignmentRule, category: str = "") -> torch.Tensor:
    """(K, 3) 3-D keypoints -> (3, 3) orthogonal T (det +-1) with T @ point in the canonical frame.

    Rows of the rotation: ex = normalised mean of (left - right) over the pairs, ez = (head - tail)
    made orthogonal to ex, ey = ez x ex; then ey -> -ey (T a reflection) if the back would be
    below the belly.
    """
    names = list(names)
    if len(names) != points.shape[0]:
        raise ValueError(f"keypoint_names: {len(names)} names for {points.shape[0]} keypoints")
    pairs = left_right_pairs(names)
    if not pairs:
        raise ValueError(f"align_to_canonical: keypoint_names {names} hold no left_*/right_* pair to fix +x")
    head, tail, back, belly = _index(names, [rule.head, rule.tail, rule.back, rule.belly], category or "given")
    left, right = zip(*pairs)
    ex = (points[list(left)] - points[list(right)]).mean(0)
    ez = points[head] - points[tail]
    ez = ez - (ez @ ex) / (ex @ ex) * ex
    if float(ex.norm()) < 1e-9 or float(ez.norm()) < 1e-9:
        raise ValueError("align_to_canonical: degenerate keypoints (left/right pairs or tail -> head of zero length)")
    ex, ez = ex / ex.norm(), ez / ez.norm()
    t = torch.stack((ex, torch.linalg.cross(ez, ex, dim=-1), ez))
    if float(t[1] @ (points[back] - points[belly])) < 0:
        t = t * t.new_tensor([1.0, -1.0, 1.0])[:, None]
    return t


def transform_result(result: SfmResult, t: torch.Tensor, aligned: bool = True) -> SfmResult:
    """The same images in new coordinates X' = T X (T (3, 3) orthogonal, det +-1).

    Cameras become R' = E R T^T with E = diag(1, 1, det T): for a reflection the depth flips so
    R' stays proper and s (R' X')[:2] = s (R X)[:2] (the images are unchanged).
    """
    det = float(torch.linalg.det(t.double()))
    if abs(abs(det) - 1) > 1e-6 or not torch.allclose(t @ t.T, torch.eye(3, dtype=t.dtype, device=t.device), atol=1e-6):
        raise ValueError(f"transform: expected an orthogonal 3 x 3 matrix, got det {det:.6g}")
    e = t.new_tensor([1.0, 1.0, 1.0 if det > 0 else -1.0])[:, None]
    rot = e * (result.rotation @ t.T.to(result.rotation.dtype))
    cam = result.camera
    camera = replace(cam, quaternion=matrix_to_quaternion(rot).to(cam.quaternion.dtype))
    return replace(result, camera=camera, keypoints=result.keypoints @ t.T.to(result.keypoints.dtype), aligned=aligned)


def _rule(category: str | None, rule: AlignmentRule | None) -> tuple[AlignmentRule, str]:
    if rule is not None:
        return rule, category or "given"
    if category not in ALIGNMENT_RULES:
        raise ValueError(f"category={category!r}: no alignment rule; expected one of {sorted(ALIGNMENT_RULES)} "
                         "or pass rule=AlignmentRule(...)")  # fmt: skip
    return ALIGNMENT_RULES[category], category


def align_to_canonical(result: SfmResult, keypoint_names: list[str], category: str | None = None,
                       rule: AlignmentRule | None = None) -> SfmResult:  # fmt: skip
    """Rotate (and if needed reflect) an SfM result into the canonical frame (+y up, head +z, symmetry x = 0).

    Args:
        result: from :func:`orthographic_sfm`.
        keypoint_names: (K,) names in the keypoints' order.
        category: a key of :data:`ALIGNMENT_RULES` ("bird", "quadruped"), unless ``rule`` is given.

    Raises:
        ValueError: no rule for the category, or the rule's keypoints / a left-right pair missing.
    """
    rule, category = _rule(category, rule)
    t = canonical_transform(result.keypoints.double(), keypoint_names, rule, category)
    return transform_result(result, t)


def structure_from_motion(keypoints, visible, keypoint_names: list[str], category: str | None = None,
                          flip_permutation=None, rule: AlignmentRule | None = None,
                          settings: SfmSettings = SfmSettings()) -> SfmResult:  # fmt: skip
    """:func:`orthographic_sfm` then :func:`align_to_canonical`: cameras and keypoints in the canonical frame.

    Args:
        keypoints: (N, K, 2) NDC y-up; visible: (N, K) bool; keypoint_names: (K,) names;
        category: "bird" | "quadruped" (picks the rule); flip_permutation: (K,) or None (no mirrored copies).

    The rule's keypoints are checked before the factorisation runs.
    """
    rule, category = _rule(category, rule)
    names = list(keypoint_names)
    _index(names, [rule.head, rule.tail, rule.back, rule.belly], category)
    if not left_right_pairs(names):
        raise ValueError(f"align_to_canonical: keypoint_names {names} hold no left_*/right_* pair to fix +x")
    result = orthographic_sfm(keypoints, visible, flip_permutation, settings)
    return align_to_canonical(result, names, category, rule)


# ----------------------------------------------------------------------------------------------
# evaluation against reference cameras (reporting only)


@dataclass(frozen=True)
class CameraErrors:
    """Per-image errors of predicted cameras against reference ones (N images).

    rotation_deg: (N,) geodesic angle between R_pred (after the global rotation, if aligned)
        and R_ref, degrees. scale_ratio: (N,) s_pred c / s_ref (c the global scale factor when
        aligned, else 1). translation: (N,) |t_pred - t_ref| NDC. global_rotation: (3, 3) G with
        R_pred G ~ R_ref (identity unless aligned). median_rotation_deg: the median of rotation_deg.
    """

    rotation_deg: torch.Tensor
    scale_ratio: torch.Tensor
    translation: torch.Tensor
    global_rotation: torch.Tensor
    median_rotation_deg: float


def _camera_parts(cam, name: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    for attr in ("scale", "translation", "quaternion"):
        if not hasattr(cam, attr):
            raise TypeError(f"{name}: expected a weak-perspective camera with .scale, .translation, .quaternion")
    q = checks.check_tensor(cam.quaternion, f"{name}.quaternion")
    dims = checks.check_shape(q, f"{name}.quaternion", ("N", 4))
    s = cam.scale.reshape(-1)
    checks.check_shape(s, f"{name}.scale", ("N",), dims)
    checks.check_shape(cam.translation, f"{name}.translation", ("N", 2), dims)
    return s.double(), cam.translation.double(), quaternion_to_matrix(q.double())


def camera_errors(pred, reference, align: bool = False, mask: torch.Tensor | None = None) -> CameraErrors:
    """Rotation, scale and translation errors of cameras ``pred`` against ``reference``.

    Args:
        pred, reference: weak-perspective cameras of the same N images (objects with scale (N,),
            translation (N, 2), quaternion (N, 4), e.g. ``renderers.cameras.WeakPerspectiveCamera``).
        align: first remove the gauge: the global rotation G minimising sum ||R_pred_i G - R_ref_i||_F^2
            (over ``mask``) and the global scale c = median(s_ref / s_pred). Off for SfM against the
            renderer's cameras (both in the canonical frame); on for checks up to the gauge.
        mask: (N,) bool, the images that fix G and c (default all); errors are returned for all.

    Returns:
        :class:`CameraErrors`; median_rotation_deg over ``mask``.
    """
    sp, tp, rp = _camera_parts(pred, "pred")
    sr, tr, rr = _camera_parts(reference, "reference")
    if rp.shape != rr.shape:
        raise ValueError(f"pred and reference: {rp.shape[0]} vs {rr.shape[0]} cameras")
    rr, sr, tr = rr.to(rp.device), sr.to(rp.device), tr.to(rp.device)
    n = rp.shape[0]
    mask = torch.ones(n, dtype=torch.bool, device=rp.device) if mask is None else mask.to(rp.device).bool()
    if mask.shape != (n,) or not bool(mask.any()):
        raise ValueError(f"mask: expected (N,) = ({n},) bool with at least one True, got shape {tuple(mask.shape)}")
    g = torch.eye(3, dtype=rp.dtype, device=rp.device)
    c = 1.0
    if align:
        u, _, vh = torch.linalg.svd((rp[mask].transpose(1, 2) @ rr[mask]).sum(0))
        d = torch.diag(rp.new_tensor([1.0, 1.0, float(torch.linalg.det(u @ vh))]))
        g = u @ d @ vh
        c = float((sr[mask] / sp[mask]).median())
    rel = (rp @ g).transpose(1, 2) @ rr
    cos = ((rel.diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2).clamp(-1, 1)
    deg = torch.rad2deg(torch.arccos(cos))
    return CameraErrors(deg, sp * c / sr, (tp - tr).norm(dim=-1), g, float(deg[mask].median()))


# ----------------------------------------------------------------------------------------------
# template initialisation


def template_on_hull(sphere_vertices: torch.Tensor, keypoints3d: torch.Tensor, mode: str = "hull",
                     symmetric: bool = True) -> torch.Tensor:  # fmt: skip
    """Place a unit-sphere template on the SfM keypoints' convex hull.

    Args:
        sphere_vertices: (V, 3) template vertices on (or about) the unit sphere around the origin;
            only their directions are used.
        keypoints3d: (K, 3) canonical-frame 3-D keypoints (:class:`SfmResult` after alignment).
        mode: "hull": each vertex moves along its direction d from the hull's centre c to the hull
            boundary, v = c + r(d) d with r(d) = min over facets (n, b) with n.d > 0 of -(n.c + b) / (n.d)
            (the hull is star-shaped from c, so the template stays star-shaped and its UV map one-to-one);
            "box": the sphere stretched per axis to the keypoints' bounding box, v = c + d * half_extent.
        symmetric: add the keypoints mirrored in x = 0 first, so the result is symmetric (for a
            template whose vertex set is, like the icosphere's) with the centre on x = 0.

    Returns:
        (V, 3) vertices, same dtype / device as ``sphere_vertices``. Concretely out[v] lies on the
        hull's boundary (mode "hull") or on the ellipsoid inscribed in the box (mode "box").

    Raises:
        ValueError: unknown mode, or keypoints spanning no volume (a flat hull).
    """
    checks.check_tensor(sphere_vertices, "sphere_vertices")
    checks.check_float(sphere_vertices, "sphere_vertices")
    checks.check_shape(sphere_vertices, "sphere_vertices", ("V", 3))
    checks.check_tensor(keypoints3d, "keypoints3d")
    checks.check_shape(keypoints3d, "keypoints3d", ("K", 3))
    if mode not in ("hull", "box"):
        raise ValueError(f"mode={mode!r}: expected 'hull' or 'box'")
    pts = keypoints3d.detach().double().cpu()
    checks.check_finite(pts, "keypoints3d")
    if symmetric:
        pts = torch.cat((pts, pts * pts.new_tensor([-1.0, 1.0, 1.0])))
    d = sphere_vertices.detach().double().cpu()
    d = d / d.norm(dim=1, keepdim=True).clamp(min=1e-12)
    if mode == "box":
        lo, hi = pts.min(0).values, pts.max(0).values
        out = (lo + hi) / 2 + d * (hi - lo) / 2
    else:
        out = _ray_hull(d, pts)
    return out.to(sphere_vertices.dtype).to(sphere_vertices.device)


def _ray_hull(d: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Directions d (V, 3) from the hull centre -> (V, 3) points on the boundary of the hull of pts (K, 3)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(pts.numpy())
    except QhullError as e:
        raise ValueError(f"keypoints3d: the keypoints span no volume, no convex hull ({str(e).splitlines()[0]})") from e
    eq = torch.from_numpy(hull.equations)  # (H, 4): n . x + b <= 0 inside, |n| = 1
    centre = pts[hull.vertices].mean(0)  # strictly inside a full-dimensional hull
    normal, offset = eq[:, :3], eq[:, 3]
    nd = d @ normal.T  # (V, H)
    gap = -(normal @ centre + offset)  # (H,) > 0
    r = torch.where(nd > 1e-12, gap / nd.clamp(min=1e-12), torch.full_like(nd, math.inf)).min(dim=1).values
    return centre + d * r[:, None]

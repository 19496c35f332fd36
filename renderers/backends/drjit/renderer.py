"""Torch <-> Dr.Jit glue of the "drjit" backend: the Renderer object and its autograd Function.

Tensors cross the boundary through DLPack without copies (CPU tensors to ``drjit.llvm.ad``
arrays, CUDA tensors to ``drjit.cuda.ad`` ones; no host round trip). For the common modes
(``backward.supported``: euclidean distance, prod/sum alpha, softmax or hard RGB, either texture
type) the forward pass records no AD graph: it keeps the pairs and per-pixel sums, and the
backward pass is the hand-written pair kernels of ``backward.py``. For the other modes the
forward pass records Dr.Jit's AD graph when torch asks for gradients and keeps it on ``ctx``;
the backward pass sets the output gradients on it and traverses it once (a second backward
through the same graph re-runs the forward first). Without an AD graph the output crosses as one
(B, 4, H, W) Dr.Jit array. Alpha only (``channels="alpha"``, :class:`_AlphaForward`) takes the
same two routes with pass 1's alpha sum alone: frozen phases and the alpha-only pair kernel of
``backward.py`` for euclidean prod / sum alpha, Dr.Jit's AD for the other modes.

Host time: the work between two host round trips is recorded once per configuration with
``dr.freeze`` and replayed (``freeze.run``; ``VMR_DRJIT_FREEZE=0`` traces every call), the
per-call scalars are cached opaque arrays, and every entry from torch opens a new Dr.Jit scope
(torch runs CUDA backward passes on a thread of its own).
"""

from __future__ import annotations

import contextlib
import math

import drjit as dr
import torch

from ... import binning
from ...checks import texels_per_side
from ...settings import RasterSettings
from .._autograd import refuse_double_backward
from . import arrays as A
from . import backward as HB
from . import passes as P
from . import terms as T
from .pairs import PairArrays, face_box_pairs

_UINT32_LIMIT = 2**32 - 1


def _to_dr(kind, tensor: torch.Tensor):
    return kind(tensor.detach().contiguous().reshape(-1))


def _head(x, shape) -> torch.Tensor:
    """The first prod(shape) entries of the flat Dr.Jit array x as a tensor of that shape (a view:
    the backward's gradients may be padded, see ``backward.pair_backward``)."""
    return x.torch()[: math.prod(shape)].reshape(shape)


def _sync_torch(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.current_stream(device).synchronize()


def _sync_drjit(device: torch.device) -> None:
    if device.type == "cuda":
        dr.sync_thread()


def _texels(textures: torch.Tensor, settings: RasterSettings) -> int:
    """R of a surface texture (R*R texels per face); for vertex colours 3 (then unused)."""
    if settings.texture_type == "vertex":
        return 3
    return texels_per_side(textures.shape[2])


def _check_sizes(face_vertices: torch.Tensor, settings: RasterSettings) -> None:
    b, f = face_vertices.shape[:2]
    h, w = settings.height, settings.width
    if b * f * 9 > _UINT32_LIMIT or b * h * w > _UINT32_LIMIT:
        raise ValueError(f"{b} x {f} faces at {h}x{w} px exceed 32-bit indices; render fewer images")
    if b * f * h * w > _UINT32_LIMIT:  # the number of candidate lanes could overflow 32 bits: check it
        # (cheap upper bound from the binning ranges, in torch)
        if int(binning.pair_counts(face_vertices.detach(), settings).sum()) > _UINT32_LIMIT:
            raise ValueError("too many pixel-face candidates for 32-bit indices; render fewer images")


def _pairs(t: A.Types, face_vertices: torch.Tensor, settings: RasterSettings, c: A.Consts, fv=None) -> PairArrays:
    """Pixel-face pairs passing the exact grown-box test, expanded from each face's conservative
    pixel box and tested in Dr.Jit (``pairs.face_box_pairs``). ``fv``: the flat Dr.Jit copy of
    face_vertices if there is one already (it is detached here)."""
    b, f = face_vertices.shape[:2]
    _check_sizes(face_vertices, settings)
    if fv is None:
        fv = _to_dr(t.Float, face_vertices)
    _sync_torch(face_vertices.device)  # Dr.Jit reads fv on its own stream
    pairs = face_box_pairs(t, dr.detach(fv), c, b * f, f, settings.height, settings.width)
    if pairs is None:  # no pair: sizes-0 arrays would not mix with the opaque scalars
        return PairArrays(dr.zeros(t.UInt32, 0), dr.zeros(t.UInt32, 0), dr.zeros(t.Float, 0), dr.zeros(t.Float, 0))
    return pairs


def _new_scope(device: torch.device) -> None:
    """Start a new Dr.Jit scope: called on entry from torch (forward, backward, zbuffer). On CUDA,
    torch runs backward passes on its own worker thread, so arrays made by one thread (the
    forward's state; the cached scalars) are used by another; Dr.Jit requires a new scope at each
    such hand-over."""
    dr.detail.new_scope(dr.JitBackend.CUDA if device.type == "cuda" else dr.JitBackend.LLVM)


def _ieee(device: torch.device, dtype: torch.dtype):
    """CUDA computes with IEEE division, reciprocal and square root (Dr.Jit's default fast-math
    mode uses approximate ones there): float64 gradients keep full accuracy, and a float32 surface
    texel, picked by floor(w R), is the one the other backends pick. The LLVM backend is IEEE anyway."""
    if device.type == "cuda":
        return dr.scoped_set_flag(dr.JitFlag.FastMath, False)
    return contextlib.nullcontext()


class _Forward:
    """One forward evaluation in Dr.Jit (optionally recording AD), kept for the backward pass.

    The common modes (``backward.supported``) take ``passes.forward`` (frozen phases, no AD
    graph; the hand-written backward where torch asks for gradients); the other modes
    ``passes.rasterize``, recording Dr.Jit's AD graph where torch asks for gradients."""

    def __init__(self, face_vertices, textures, settings: RasterSettings, grad_fv: bool, grad_tex: bool):
        self.shape = face_vertices.shape
        self.tex_shape = textures.shape
        self.device = face_vertices.device
        _new_scope(self.device)
        self.dtype = face_vertices.dtype
        self.settings = settings
        t = A.types_for(self.device.type, self.dtype == torch.float64)
        self.t = t
        texels = _texels(textures, settings)
        self.tex_per_face = 3 if settings.texture_type == "vertex" else texels * texels
        self.c = c = A.make_consts(t, settings, texels)
        b, f = self.shape[:2]
        self.n_pixels = n_pixels = b * settings.height * settings.width
        self.fv = _to_dr(t.Float, face_vertices)
        self.tex = _to_dr(t.Float, textures)
        self.grad_fv, self.grad_tex = grad_fv, grad_tex
        # the common modes get a hand-written backward (backward.py); the rest Dr.Jit's AD
        fast = HB.supported(settings)
        self.hand = (grad_fv or grad_tex) and fast
        self.state = self.outs = None
        self.dims = A.dims_for(t, b * f, f, settings.height, settings.width)
        if fast:
            _check_sizes(face_vertices, settings)
            _sync_torch(self.device)  # Dr.Jit reads fv and tex on its own stream
            with _ieee(self.device, self.dtype):
                self.packed, self.state = P.forward(t, self.fv, self.tex, settings, c, self.dims, b * f, n_pixels,
                                                    self.tex_per_face, self.hand)  # fmt: skip
        else:
            with _ieee(self.device, self.dtype):
                pairs = _pairs(t, face_vertices, settings, c, self.fv)
            if grad_fv:
                dr.enable_grad(self.fv)
            if grad_tex:
                dr.enable_grad(self.tex)
            with _ieee(self.device, self.dtype):
                outs = P.rasterize(t, self.fv, self.tex, pairs, settings, c, n_pixels, f, self.tex_per_face)
                if grad_fv or grad_tex:
                    self.outs, self.packed = outs, None
                    dr.eval(*outs)
                else:  # no AD graph: one (B, 4, H, W) array for torch (no per-plane conversion, no stack)
                    hw = settings.height * settings.width
                    self.packed = P.pack(t, outs, self.dims, n_pixels, hw)
                    dr.eval(self.packed)
        _sync_drjit(self.device)
        self.consumed = False

    def rgba(self) -> torch.Tensor:
        b, _ = self.shape[:2]
        h, w = self.settings.height, self.settings.width
        if self.packed is not None:
            # Dr.Jit's array as is: the backward keeps its own copies of what it needs, so what
            # torch does to its output cannot reach them
            x = self.packed.torch()
            self.packed = None
            return x.reshape(b, 4, h, w).to(self.dtype)
        planes = [o.torch().reshape(b, h, w) for o in self.outs]
        return torch.stack(planes, dim=1).to(self.dtype)

    def backward(self, grad_rgba: torch.Tensor):
        t = self.t
        _new_scope(self.device)
        if self.hand:
            return self._hand_backward(grad_rgba.detach().to(self.dtype).contiguous())  # (B, 4, H, W)
        g = grad_rgba.detach().to(self.dtype).transpose(0, 1).contiguous()  # (4, B, H, W)
        _sync_torch(self.device)
        attached = []
        for k, out in enumerate(self.outs):
            if dr.grad_enabled(out):
                dr.set_grad(out, _to_dr(t.Float, g[k]))
                attached.append(out)
        gfv = gtex = None
        with _ieee(self.device, self.dtype):
            if attached:
                dr.enqueue(dr.ADMode.Backward, *attached)
                dr.traverse(dr.ADMode.Backward)
            if dr.grad_enabled(self.fv):
                gfv = dr.grad(self.fv)
                dr.eval(gfv)
            if dr.grad_enabled(self.tex):
                gtex = dr.grad(self.tex)
                dr.eval(gtex)
        self.consumed = True
        _sync_drjit(self.device)
        gfv = gfv.torch().reshape(self.shape).clone() if gfv is not None else None
        gtex = gtex.torch().reshape(self.tex_shape).clone() if gtex is not None else None
        return gfv, gtex

    def _hand_backward(self, g: torch.Tensor):
        t = self.t
        _sync_torch(self.device)
        with _ieee(self.device, self.dtype):
            gfv, gtex = HB.pair_backward(t, self.fv, self.tex, self.state, _to_dr(t.Float, g), self.settings, self.c,
                                         self.dims, self.n_pixels, self.tex_per_face, self.grad_fv, self.grad_tex)  # fmt: skip
            dr.eval(*[x for x in (gfv, gtex) if x is not None])
        _sync_drjit(self.device)
        # (a second backward through the same state is fine: nothing here is consumed). The
        # gradients are fresh arrays that only the returned tensors reference: no copy needed
        # (views of their first entries: they may be padded)
        gfv = _head(gfv, self.shape) if gfv is not None else None
        gtex = _head(gtex, self.tex_shape) if gtex is not None else None
        return gfv, gtex


class _AlphaForward:
    """One alpha-only forward evaluation (``settings.channels == "alpha"``), kept for the backward:
    face_vertices (B, F, 3, 3) -> alpha (B, 1, H, W). The modes of ``backward.supported_alpha``
    take ``passes.forward_alpha`` (frozen, no AD graph; the hand-written alpha backward), the
    others ``passes.alpha``, recording Dr.Jit's AD graph where torch asks for gradients."""

    def __init__(self, face_vertices, settings: RasterSettings, grad_fv: bool):
        self.shape = face_vertices.shape
        self.device = face_vertices.device
        _new_scope(self.device)
        self.dtype = face_vertices.dtype
        self.settings = settings
        self.t = t = A.types_for(self.device.type, self.dtype == torch.float64)
        self.c = c = A.make_consts(t, settings, 1)
        b, f = self.shape[:2]
        self.n_pixels = b * settings.height * settings.width
        self.dims = A.dims_for(t, b * f, f, settings.height, settings.width)
        self.fv = _to_dr(t.Float, face_vertices)
        self.hand = HB.supported_alpha(settings)
        self.state = None
        with _ieee(self.device, self.dtype):
            if self.hand:
                _check_sizes(face_vertices, settings)
                _sync_torch(self.device)  # Dr.Jit reads fv on its own stream
                self.out, self.state = P.forward_alpha(t, self.fv, settings, c, self.dims, b * f, self.n_pixels, grad_fv)
            else:
                pairs = _pairs(t, face_vertices, settings, c, self.fv)
                if grad_fv:
                    dr.enable_grad(self.fv)
                self.out = P.alpha(t, self.fv, pairs, settings, c, self.n_pixels, f)
            dr.eval(self.out)
        _sync_drjit(self.device)
        self.consumed = False

    def alpha(self) -> torch.Tensor:
        b, h, w = self.shape[0], self.settings.height, self.settings.width
        x = self.out.torch().reshape(b, 1, h, w).to(self.dtype)
        if self.hand:  # the backward needs only the state: hand Dr.Jit's array over as is
            self.out = None
            return x
        return x.clone()  # the AD graph keeps self.out: torch must not write into it

    def backward(self, grad_alpha: torch.Tensor) -> torch.Tensor:
        """grad_alpha (B, 1, H, W) -> grad of face_vertices (B, F, 3, 3)."""
        t = self.t
        _new_scope(self.device)
        g = _to_dr(t.Float, grad_alpha.detach().to(self.dtype))
        _sync_torch(self.device)
        with _ieee(self.device, self.dtype):
            if self.hand:
                gfv = HB.alpha_backward(t, self.fv, self.state, g, self.settings, self.c, self.dims, self.n_pixels)
            elif dr.grad_enabled(self.out):  # (hard alpha, or no pair: no graph, a zero gradient)
                dr.set_grad(self.out, g)
                dr.enqueue(dr.ADMode.Backward, self.out)
                dr.traverse(dr.ADMode.Backward)
                gfv = dr.grad(self.fv)
                self.consumed = True
            else:
                gfv = dr.zeros(t.Float, dr.width(self.fv))
            dr.eval(gfv)
        _sync_drjit(self.device)
        return _head(gfv, self.shape).clone()


class _RasterizeAlpha(torch.autograd.Function):
    @staticmethod
    def forward(ctx, face_vertices, settings):
        state = _AlphaForward(face_vertices, settings, ctx.needs_input_grad[0])
        out = state.alpha()
        if ctx.needs_input_grad[0]:
            ctx.state = state
            ctx.save_for_backward(face_vertices)
        return out

    @staticmethod
    def backward(ctx, grad_alpha):
        refuse_double_backward("drjit")
        if not ctx.needs_input_grad[0]:
            return None, None
        (face_vertices,) = ctx.saved_tensors
        state = ctx.state
        if state.consumed:  # a second backward (retain_graph=True): record the graph again
            state = _AlphaForward(face_vertices, state.settings, True)
        return state.backward(grad_alpha), None


class _Rasterize(torch.autograd.Function):
    @staticmethod
    def forward(ctx, face_vertices, textures, settings):
        grad_fv, grad_tex = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        state = _Forward(face_vertices, textures, settings, grad_fv, grad_tex)
        out = state.rgba()
        if grad_fv or grad_tex:
            ctx.state = state
            ctx.save_for_backward(face_vertices, textures)
        return out

    @staticmethod
    def backward(ctx, grad_rgba):
        refuse_double_backward("drjit")
        face_vertices, textures = ctx.saved_tensors
        state = ctx.state
        if state.consumed:  # a second backward (retain_graph=True): record the graph again
            state = _Forward(face_vertices, textures, state.settings, *ctx.needs_input_grad[:2])
        gfv, gtex = state.backward(grad_rgba)
        if not ctx.needs_input_grad[0]:
            gfv = None
        if not ctx.needs_input_grad[1]:
            gtex = None
        return gfv, gtex, None


class DrJitRenderer:
    """The spec's soft rasterizer on Dr.Jit arrays.

    ``rasterize``: face_vertices (B, F, 3, 3) and textures (B, F, R*R, 3) | (B, F, 3, 3) of one
    float dtype and device -> rgba (B, 4, H, W), differentiable w.r.t. both through autograd.
    With ``settings.channels == "alpha"``, textures None -> alpha (B, 1, H, W), differentiable
    w.r.t. face_vertices.
    ``zbuffer``: face_vertices (B, F, 3, 3) -> depth (B, H, W) (-1 = none) and face index
    (B, H, W) int64 in [0, F) (-1 = none). Inputs arrive validated (``renderers.api``).
    """

    name = "drjit"
    devices = ("cpu", "cuda")
    supports_float64 = True
    # the gradient comes from Dr.Jit (hand-written or its AD), outside torch's graph
    supports_double_backward = False
    # the forward's per-pixel sums use atomics (CUDA) or per-thread copies (the LLVM backend's
    # threads), and so does the LLVM backward: the order, and so the last bits of a sum, can
    # vary run to run (the CUDA backward's order is fixed: see reentrant)
    deterministic = ()

    def reentrant(self, settings: RasterSettings) -> tuple[str, ...]:
        """The devices on which the hand-written backward sums per face in a fixed order
        (``backward.face_runs``: CUDA), in the modes it covers: there, backward passes of one
        forward call repeat their gradients bit for bit (the forward's per-pixel sums still
        vary run to run, so the backend is not ``deterministic``)."""
        hand = HB.supported_alpha(settings) if settings.alpha_only else HB.supported(settings)
        return tuple(d for d in self.devices if hand and HB.runs_on(d))

    def __init__(self, llvm_version=None, devices=("cpu", "cuda")):
        self.llvm_version = llvm_version
        self.devices = tuple(devices)

    def rasterize(self, face_vertices: torch.Tensor, textures: torch.Tensor | None,
                  settings: RasterSettings) -> torch.Tensor:  # fmt: skip
        if settings.alpha_only:  # textures None -> alpha (B, 1, H, W)
            return _RasterizeAlpha.apply(face_vertices, settings)
        return _Rasterize.apply(face_vertices, textures, settings)

    def zbuffer(self, face_vertices: torch.Tensor, settings: RasterSettings) -> tuple[torch.Tensor, torch.Tensor]:
        b, f = face_vertices.shape[:2]
        h, w = settings.height, settings.width
        _new_scope(face_vertices.device)
        t = A.types_for(face_vertices.device.type, face_vertices.dtype == torch.float64)
        c = A.make_consts(t, settings, 1)
        with _ieee(face_vertices.device, face_vertices.dtype):
            pairs = _pairs(t, face_vertices, settings, c)
            if dr.width(pairs.bf) == 0:
                full = torch.full((b, h, w), -1, device=face_vertices.device)
                return full.to(face_vertices.dtype), full.to(torch.int64)
            fv = _to_dr(t.Float, face_vertices)
            v = T.gather_face(t, fv, pairs.bf)
            terms = T.pair_terms(t, v, pairs.px, pairs.py, c, settings)
            zmin, fmin, has = P.zbuffer(t, terms, pairs, b * h * w)
            per_batch = dr.arange(t.UInt32, b * h * w) // A.opaque(t.UInt32, h * w) * A.opaque(t.UInt32, f)
            depth = dr.select(has, zmin, -1.0)
            index = dr.select(has, t.Int32(fmin - per_batch), -1)
            dr.eval(depth, index)
        _sync_drjit(face_vertices.device)
        depth_t = depth.torch().reshape(b, h, w).to(face_vertices.dtype).clone()
        index_t = index.torch().reshape(b, h, w).to(torch.int64)
        return depth_t, index_t

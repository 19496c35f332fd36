"""The reconstruction network: image -> shape coefficients, deformation, texture flow, camera.

::

    image (B, 3, S, S) in [0, 1]
      -> ImageNet normalisation -> ResNet encoder (layer4: (B, C, S/32, S/32), C = 512 or 2048;
         S/16 without the stem's max pool, ``ModelConfig.stem_pool``)
      -> [ResNet-50: 1x1 conv C -> 256, norm, LeakyReLU]
      -> adaptive average pool to P x P (P = pool_size >= 2: any input size >= 32 px works)
      -> 4x4 stride-2 conv to 256 channels, norm, LeakyReLU -> flatten (B, 256 * (P/2)^2)
      -> two fully connected layers to a 200-d feature (B, 200)
      -> heads: beta (B, Nb) softmax; dV (B, V, 3); texture flow (B, 2, H_uv, W_uv) tanh;
         camera (B, 7) = (scale, tx, ty, qw, qx, qy, qz)

Normalisation (``ModelConfig.norm``): "batch" is ACMR as CMR (BatchNorm in the encoder, the neck
conv, the fully connected layers and the flow decoder); "group" is ACMR-vid, with no BatchNorm
anywhere (GroupNorm in every conv, no norm in the fully connected layers), because test-time
tuning on a few frames breaks BatchNorm statistics. ResNet-18 with GroupNorm is the CPU default.

Conventions: texture flow channels are (x right, y down) in ``grid_sample`` grid units of the
network's input crop; the camera is the renderer's weak perspective (scale, NDC translation,
unit quaternion real part first), to be read by ``WeakPerspectiveCamera.from_vector``. The mesh
is ``V = sum_i beta_i V_i + dV`` (:func:`compose_shape`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
import torch.nn.functional as F
from torch import nn

from . import resnet
from .template import Symmetry, expand_symmetric

ENCODERS = ("resnet18", "resnet50")
NORMS = ("batch", "group")
NECK_CHANNELS = 256  # CMR's 4x4 stride-2 conv width
FEATURE_DIM = 200  # CMR's nz_feat
FLOW_STAGES = 5  # the flow decoder doubles the side 5 times, so H_uv and W_uv are multiples of 2^5
FLOW_WIDTHS = (256, 128, 64, 32, 16, 8)  # channels before / after each decoder stage
LEAKY_SLOPE = 0.2  # CMR's LeakyReLU slope
DEFORM_INIT_STD = 1e-4  # dV head weights ~ N(0, 1e-4^2), bias 0: dV starts at ~1e-4 of the feature norm
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class ModelConfig:
    """Settings of :class:`ReconstructionNet`, validated on construction.

    encoder: "resnet18" | "resnet50". norm: "batch" (ACMR) | "group" (ACMR-vid).
    gn_groups: GroupNorm groups (the flow decoder's narrow convs use gcd(gn_groups, channels)).
    num_bases: N_b shape bases that beta mixes (1: a single template, beta = 1).
    num_vertices: V of the template/bases. uv_size: (H_uv, W_uv) of the texture flow, multiples of 32.
    symmetric_dv: predict dV for one half (and the centre plane) and mirror it (needs the template's Symmetry).
    pool_size: P of the adaptive pool before the neck conv (even, >= 2).
    stem_pool: keep the ResNet stem's max pool (False: layer4 at S/16 instead of S/32, about 3x
    the encoder's compute; a 64 px crop then gives a 4 x 4 map instead of 2 x 2).
    init_scale: camera scale at initialisation (the scale head's bias; scale = relu(x + 1) + 1e-12).
    init_quaternion: (w, x, y, z), the quaternion head's bias (normalised with the output).
    normalize_input: subtract ImageNet mean / divide by std inside ``forward`` (images in [0, 1]).
    """

    encoder: str = "resnet18"
    norm: str = "group"
    gn_groups: int = 32
    num_bases: int = 1
    num_vertices: int = 642
    uv_size: tuple[int, int] = (64, 128)
    symmetric_dv: bool = False
    pool_size: int = 4
    stem_pool: bool = True
    init_scale: float = 1.0
    init_quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    normalize_input: bool = True

    def __post_init__(self):
        if self.encoder not in ENCODERS:
            raise ValueError(f"ModelConfig.encoder: {self.encoder!r} is not one of {ENCODERS}")
        if self.norm not in NORMS:
            raise ValueError(f"ModelConfig.norm: {self.norm!r} is not one of {NORMS}")
        for name in ("gn_groups", "num_bases", "num_vertices"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"ModelConfig.{name}: expected an integer >= 1, got {value!r}")
        if resnet.STEM_WIDTH % self.gn_groups:  # every ResNet width is a multiple of the stem's 64
            raise ValueError(f"ModelConfig.gn_groups: must divide {resnet.STEM_WIDTH}, got {self.gn_groups}")
        for name in ("symmetric_dv", "stem_pool", "normalize_input"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ModelConfig.{name}: expected True or False, got {getattr(self, name)!r}")
        if not isinstance(self.pool_size, int) or self.pool_size < 2 or self.pool_size % 2:
            raise ValueError(f"ModelConfig.pool_size: expected an even integer >= 2, got {self.pool_size!r}")
        step = 2**FLOW_STAGES
        uv = self.uv_size
        if (
            not isinstance(uv, (tuple, list))
            or len(uv) != 2
            or any(not isinstance(s, int) or s < step or s % step for s in uv)
        ):
            raise ValueError(f"ModelConfig.uv_size: expected (H_uv, W_uv), multiples of {step}, got {self.uv_size!r}")
        object.__setattr__(self, "uv_size", tuple(int(s) for s in self.uv_size))
        if not (isinstance(self.init_scale, (int, float)) and math.isfinite(self.init_scale) and self.init_scale > 0):
            raise ValueError(f"ModelConfig.init_scale: expected > 0, got {self.init_scale!r}")
        q = tuple(float(c) for c in self.init_quaternion) if isinstance(self.init_quaternion, (tuple, list)) else ()
        if len(q) != 4 or not all(map(math.isfinite, q)) or math.hypot(*q) == 0:
            raise ValueError(
                f"ModelConfig.init_quaternion: expected a nonzero (w, x, y, z), got {self.init_quaternion!r}"
            )
        object.__setattr__(self, "init_quaternion", q)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class StageFlags:
    """Which parts train in a stage. ``train_*`` sets ``requires_grad`` of that part's parameters.

    use_deform=False makes dV exactly zero (the stage-2 warm-up "without dV"); its head then gets
    no gradient whatever ``train_deform`` says.
    """

    train_encoder: bool = True  # ResNet, neck and fully connected layers
    train_basis: bool = True
    train_deform: bool = True
    train_texture: bool = True
    train_camera: bool = True
    use_deform: bool = True


@dataclass
class Prediction:
    """The network's output for a batch of B images.

    beta (B, Nb) softmax weights (sum 1); dV (B, V, 3) per-vertex offsets in the canonical frame;
    flow (B, 2, H_uv, W_uv) in [-1, 1], flow[b, :, i, j] = grid (x right, y down) of the input crop
    where UV pixel (i, j) takes its colour; cam (B, 7) = (scale > 0, tx, ty, unit quaternion w, x, y, z);
    feature (B, 200) the shared code.
    """

    beta: torch.Tensor
    dV: torch.Tensor
    flow: torch.Tensor
    cam: torch.Tensor
    feature: torch.Tensor


def compose_shape(bases: torch.Tensor, beta: torch.Tensor, dV: torch.Tensor) -> torch.Tensor:
    """bases (Nb, V, 3), beta (B, Nb), dV (B, V, 3) -> verts (B, V, 3).

    Concretely, verts[b, v, c] = sum_i beta[b, i] * bases[i, v, c] + dV[b, v, c].
    """
    for name, t in (("bases", bases), ("beta", beta), ("dV", dV)):
        if not isinstance(t, torch.Tensor):
            raise TypeError(f"compose_shape: {name} must be a torch.Tensor, got {type(t).__name__}")
    if bases.dim() != 3 or bases.shape[-1] != 3:
        raise ValueError(f"compose_shape: bases must be (Nb, V, 3), got {tuple(bases.shape)}")
    if beta.dim() != 2 or beta.shape[1] != bases.shape[0]:
        raise ValueError(f"compose_shape: beta must be (B, Nb={bases.shape[0]}), got {tuple(beta.shape)}")
    if dV.shape != (beta.shape[0], bases.shape[1], 3):
        raise ValueError(f"compose_shape: dV must be (B={beta.shape[0]}, V={bases.shape[1]}, 3), got {tuple(dV.shape)}")
    return torch.einsum("bi,ivc->bvc", beta, bases) + dV


def _norm2d(cfg: ModelConfig, channels: int) -> nn.Module:
    if cfg.norm == "batch":
        return nn.BatchNorm2d(channels)
    return nn.GroupNorm(math.gcd(cfg.gn_groups, channels), channels)


def _conv_block(cfg: ModelConfig, c_in: int, c_out: int, kernel: int, stride: int, padding: int) -> nn.Sequential:
    # conv without bias (the norm that follows has its own shift) + norm + LeakyReLU
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=padding, bias=False),
        _norm2d(cfg, c_out),
        nn.LeakyReLU(LEAKY_SLOPE, inplace=True),
    )


def _fc_block(cfg: ModelConfig, c_in: int, c_out: int) -> nn.Sequential:
    # ACMR: Linear + BatchNorm1d + LeakyReLU (CMR's fc_stack); ACMR-vid: no norm in fully connected layers
    layers: list[nn.Module] = [nn.Linear(c_in, c_out)]
    if cfg.norm == "batch":
        layers.append(nn.BatchNorm1d(c_out))
    layers.append(nn.LeakyReLU(LEAKY_SLOPE, inplace=True))
    return nn.Sequential(*layers)


class Encoder(nn.Module):
    """images (B, 3, H, W) -> feature (B, 200): ResNet, neck conv(s), two fully connected layers."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        norm_layer = nn.BatchNorm2d if cfg.norm == "batch" else resnet.group_norm(cfg.gn_groups)
        self.resnet = resnet.ResNet(cfg.encoder, norm_layer=norm_layer, num_classes=None, stem_pool=cfg.stem_pool)
        c = self.resnet.out_channels
        wide = cfg.encoder == "resnet50"  # ResNet-50 only: a 1x1 conv 2048 -> 256 before the pool
        self.reduce = _conv_block(cfg, c, NECK_CHANNELS, 1, 1, 0) if wide else nn.Identity()
        c_neck = NECK_CHANNELS if wide else c
        self.pool = nn.AdaptiveAvgPool2d(cfg.pool_size)
        self.neck = _conv_block(cfg, c_neck, NECK_CHANNELS, 4, 2, 1)  # P x P -> P/2 x P/2
        flat = NECK_CHANNELS * (cfg.pool_size // 2) ** 2
        self.fc = nn.Sequential(_fc_block(cfg, flat, FEATURE_DIM), _fc_block(cfg, FEATURE_DIM, FEATURE_DIM))
        mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
        self.normalize_input = cfg.normalize_input
        self.register_buffer("mean", mean, persistent=False)
        self.register_buffer("std", std, persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if self.normalize_input:
            images = (images - self.mean) / self.std
        f = self.pool(self.reduce(self.resnet.features(images)))
        return self.fc(torch.flatten(self.neck(f), 1))


class FlowDecoder(nn.Module):
    """feature (B, 200) -> texture flow (B, 2, H_uv, W_uv) in (-1, 1).

    One linear layer to a (256, H_uv/32, W_uv/32) map, 5 stages of (bilinear x2 upsampling,
    3x3 conv, norm, LeakyReLU) with widths 256 -> 128 -> 64 -> 32 -> 16 -> 8, a 3x3 conv to 2
    channels, tanh. (CMR's single 8192 x 8192 linear layer would be 335 MB.)
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.base = (cfg.uv_size[0] // 2**FLOW_STAGES, cfg.uv_size[1] // 2**FLOW_STAGES)
        self.linear = nn.Linear(FEATURE_DIM, FLOW_WIDTHS[0] * self.base[0] * self.base[1])
        stages = []
        for c_in, c_out in zip(FLOW_WIDTHS[:-1], FLOW_WIDTHS[1:]):
            stages += [
                nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
                _conv_block(cfg, c_in, c_out, 3, 1, 1),
            ]
        self.stages = nn.Sequential(*stages)
        self.out = nn.Conv2d(FLOW_WIDTHS[-1], 2, 3, padding=1)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        x = self.linear(feature).view(feature.shape[0], FLOW_WIDTHS[0], *self.base)
        return torch.tanh(self.out(self.stages(x)))


class CameraHead(nn.Module):
    """feature (B, 200) -> cam (B, 7): scale = relu(x + 1) + 1e-12, translation (2), unit quaternion (4)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.scale = nn.Linear(FEATURE_DIM, 1)
        self.translation = nn.Linear(FEATURE_DIM, 2)
        self.quaternion = nn.Linear(FEATURE_DIM, 4)
        with torch.no_grad():
            # at a zero feature: scale = relu(bias + 1) = init_scale, translation 0, q = init_quaternion normalised
            self.scale.bias.fill_(cfg.init_scale - 1.0)
            self.translation.bias.zero_()
            self.quaternion.bias.copy_(torch.tensor(cfg.init_quaternion))

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        scale = F.relu(self.scale(feature) + 1.0) + 1e-12
        q = F.normalize(self.quaternion(feature), dim=-1, eps=1e-12)
        return torch.cat((scale, self.translation(feature), q), dim=-1)


class DeformHead(nn.Module):
    """feature (B, 200) -> dV (B, V, 3), near zero at initialisation.

    With a template ``Symmetry`` (:mod:`vmr.model.template`), only its Vh independent vertices
    are predicted and :func:`~vmr.model.template.expand_symmetric` mirrors them (x negated on the
    mirrored side, x = 0 exactly on the centre plane), so the deformed mesh stays symmetric.
    """

    def __init__(self, cfg: ModelConfig, symmetry: Symmetry | None):
        super().__init__()
        if cfg.symmetric_dv:
            if symmetry is None:
                raise ValueError(
                    "ModelConfig.symmetric_dv=True needs the template's symmetry (vmr.model.template.Symmetry)"
                )
            if symmetry.mirror.numel() != cfg.num_vertices:
                raise ValueError(
                    f"symmetry: made for {symmetry.mirror.numel()} vertices, ModelConfig.num_vertices={cfg.num_vertices}"
                )
            predicted = symmetry.num_half
        else:
            if symmetry is not None:
                raise ValueError("symmetry was given but ModelConfig.symmetric_dv is False")
            predicted = cfg.num_vertices
        self.symmetry = symmetry  # plain attribute: expand_symmetric moves its indices to the input's device
        self.linear = nn.Linear(FEATURE_DIM, predicted * 3)
        nn.init.normal_(self.linear.weight, std=DEFORM_INIT_STD)
        nn.init.zeros_(self.linear.bias)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        d = self.linear(feature).view(feature.shape[0], -1, 3)
        return d if self.symmetry is None else expand_symmetric(d, self.symmetry)


class ReconstructionNet(nn.Module):
    """ACMR / ACMR-vid network: images (B, 3, H, W) in [0, 1] -> :class:`Prediction`.

    H, W >= 32 (any size: the adaptive pool fixes the neck's input at P x P). The shape bases
    are not part of the network (they are data: pass them to :func:`compose_shape`).
    ``symmetry``: the template's ``Symmetry``, required with ``cfg.symmetric_dv``.
    """

    def __init__(self, cfg: ModelConfig | None = None, symmetry: Symmetry | None = None):
        super().__init__()
        cfg = ModelConfig() if cfg is None else cfg
        if not isinstance(cfg, ModelConfig):
            raise TypeError(f"cfg: expected a ModelConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.basis = nn.Linear(FEATURE_DIM, cfg.num_bases)
        self.deform = DeformHead(cfg, symmetry)
        self.texture = FlowDecoder(cfg)
        self.camera = CameraHead(cfg)
        self.stage = StageFlags()

    def parts(self) -> dict[str, nn.Module]:
        """The modules each ``StageFlags.train_*`` flag governs."""
        return {"encoder": self.encoder, "basis": self.basis, "deform": self.deform,
                "texture": self.texture, "camera": self.camera}  # fmt: skip

    def set_stage(self, flags: StageFlags) -> None:
        """Freeze / unfreeze parts (``requires_grad``) and switch dV on or off for later calls."""
        if not isinstance(flags, StageFlags):
            raise TypeError(f"flags: expected StageFlags, got {type(flags).__name__}")
        for name, module in self.parts().items():
            train = getattr(flags, f"train_{name}") and (name != "deform" or flags.use_deform)
            for p in module.parameters():
                p.requires_grad_(train)
        self.stage = flags

    def load_encoder_weights(self, source) -> resnet.LoadReport:
        """Load torchvision ResNet weights (file or state dict) into the encoder's ResNet; see
        :func:`vmr.model.resnet.load_torchvision_weights` (``fc`` is skipped: the encoder has none)."""
        return resnet.load_torchvision_weights(self.encoder.resnet, source)

    def forward(self, images: torch.Tensor) -> Prediction:
        if not isinstance(images, torch.Tensor):
            raise TypeError(f"images: expected a torch.Tensor, got {type(images).__name__}")
        if images.dim() != 4 or images.shape[1] != 3 or min(images.shape[2:]) < 32:
            raise ValueError(f"images: expected shape (B, 3, H, W) with H, W >= 32, got {tuple(images.shape)}")
        feature = self.encoder(images)
        b = feature.shape[0]
        if self.stage.use_deform:
            dV = self.deform(feature)
        else:
            dV = feature.new_zeros(b, self.cfg.num_vertices, 3)
        return Prediction(
            beta=torch.softmax(self.basis(feature), dim=-1),
            dV=dV,
            flow=self.texture(feature),
            cam=self.camera(feature),
            feature=feature,
        )

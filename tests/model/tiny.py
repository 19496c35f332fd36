"""A tiny untrained CategoryModel for the predict / evaluate tests (level-2 icosphere, R = 2, UV 32 x 64)."""

from pathlib import Path

import torch

from vmr.model.io import save_model
from vmr.model.model import CategoryModel
from vmr.model.network import ModelConfig
from vmr.model.template import icosphere_template

#: The tiny model's input size (recorded in its meta, as ``vmr predict`` reads it).
TINY_IMAGE_SIZE = 64


def tiny_model(seed: int = 0) -> CategoryModel:
    """CategoryModel(ModelConfig(num_vertices=162, uv_size=(32, 64)), icosphere_template(2), texels_per_side=2)."""
    torch.manual_seed(seed)
    template = icosphere_template(2)
    cfg = ModelConfig(num_vertices=template.num_vertices, uv_size=(32, 64))
    return CategoryModel(cfg, template, texels_per_side=2).eval()


def write_tiny_model(path, seed: int = 0) -> Path:
    """Save :func:`tiny_model` with ``save_model`` (fp16) and meta {"image_size": 64}."""
    return save_model(path, tiny_model(seed), {"image_size": TINY_IMAGE_SIZE, "stage": "untrained"})

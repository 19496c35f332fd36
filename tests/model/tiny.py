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


def run_vmr(argv, add_command, monkeypatch) -> int:
    """``vmr.cli.main(["--threads", "1", *argv])``, argv[0] the command, registered by ``add_command``
    on the parser unless ``vmr.cli`` has it already (the real error path: one line on stderr, exit 2)."""
    import argparse

    import vmr.cli

    argv = [str(a) for a in argv]
    original = vmr.cli.build_parser

    def build():
        parser = original()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        if argv[0] not in sub.choices:  # argv[0]: the command's name
            add_command(sub)
        return parser

    monkeypatch.setattr(vmr.cli, "build_parser", build)
    monkeypatch.setenv("VMR_WARP_THREADS", "1")  # --threads sets it; restored after the test
    return vmr.cli.main(["--threads", "1", *argv])

"""Every shipped training config (configs/train/*.json) loads as a TrainConfig."""

import json
from pathlib import Path

import pytest

from vmr.model.train import TrainConfig

CONFIGS = sorted((Path(__file__).resolve().parents[2] / "configs" / "train").glob("*.json"))


def test_configs_exist():
    assert CONFIGS, "configs/train has no JSON file"


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.stem)
def test_config_loads(path):
    raw = json.loads(path.read_text())
    cfg = TrainConfig.from_dict(raw)
    as_json = cfg.to_dict()  # tuples (uv_size, lr_steps) as the file's lists
    for key, value in raw.items():
        got = getattr(cfg, key)
        if isinstance(value, dict):
            assert {k: getattr(got, k) for k in value} == value, key
        else:
            assert as_json[key] == value, key

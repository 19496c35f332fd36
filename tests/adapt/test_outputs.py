"""Output helpers: the GLB's texture is the visibility-weighted mean of the frames' textures."""

from types import SimpleNamespace

import numpy as np
import torch

from tests.model.tiny import tiny_model
from vmr.adapt.adapt import FramePredictions
from vmr.adapt.outputs import mean_texture


def test_mean_texture_takes_each_side_from_the_frame_that_sees_it():
    """Frame 0 sees the sphere's front (+z) and is red, frame 1 its back and is blue: the front of the
    UV texture (u = 0) is red, the back (u = +-1, the image's left and right edges) blue; a plain mean
    would be purple everywhere."""
    model = tiny_model()
    s = 64
    images = torch.zeros(2, 3, s, s)
    images[0, 0] = 1.0
    images[1, 2] = 1.0
    preds = FramePredictions.empty(2, model)
    preds.verts[:] = model.template_vertices
    preds.cam[0] = torch.tensor([0.8, 0, 0, 1.0, 0, 0, 0])
    preds.cam[1] = torch.tensor([0.8, 0, 0, 0.0, 0, 1.0, 0])  # turned 180 degrees about +y
    result = SimpleNamespace(renderer="torch", z_offset=model.z_offset,
                             frames=SimpleNamespace(size=s, images=images))
    tex = mean_texture(result, model, preds, (16, 32)).astype(np.float64)
    front = tex[4:12, 14:18].reshape(-1, 3).mean(0)
    back = np.concatenate((tex[4:12, :2], tex[4:12, -2:]), 1).reshape(-1, 3).mean(0)
    assert front[0] > 240 and front[2] < 15, front
    assert back[2] > 240 and back[0] < 15, back

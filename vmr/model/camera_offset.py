"""Turning a prediction's camera about the canonical up axis (the camera hypotheses of ``vmr adapt`` and
``vmr predict --camera-hypotheses``).

A model trained on single images of a category may see an animal from the wrong side. An offset
rotation ``offset`` (4,) turns the mesh about +y in its canonical frame before the predicted camera
sees it: the camera vector (s, t, q) becomes (s, t, q * offset) (Hamilton product, w first).
"""

from __future__ import annotations

import dataclasses
import math

import torch

from renderers.cameras import WeakPerspectiveCamera, axis_angle_to_quaternion, quaternion_multiply

from .model import Reconstruction


def azimuth_quaternion(degrees: float, dtype=torch.float32, device=None) -> torch.Tensor:
    """(4,) quaternion (w first) of the rotation by ``degrees`` about the canonical +y axis."""
    axis = torch.tensor([0.0, 1.0, 0.0], dtype=dtype, device=device)
    return axis_angle_to_quaternion(axis, torch.tensor(math.radians(degrees), dtype=dtype, device=device))


def with_camera_offset(rec: Reconstruction, offset: torch.Tensor | None) -> Reconstruction:
    """``rec`` with its cameras turned by ``offset`` (4,) (None: unchanged): q -> q * offset.

    Concretely the new camera vector is (s, t_x, t_y, q * offset) for every image (rotate by ``offset``
    first); gradients reach the network's camera head through it.
    """
    if offset is None:
        return rec
    cam = rec.prediction.cam
    q = quaternion_multiply(cam[:, 3:], offset.to(cam)[None].expand(cam.shape[0], 4))
    new_cam = torch.cat((cam[:, :3], q), dim=1)
    camera = WeakPerspectiveCamera.from_vector(new_cam, z_offset=rec.camera.z_offset)
    return dataclasses.replace(rec, camera=camera, prediction=dataclasses.replace(rec.prediction, cam=new_cam))

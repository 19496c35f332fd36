"""Mesh regularisers: uniform Laplacian smoothing and edge-length terms."""

from __future__ import annotations

import torch


def edges(faces: torch.Tensor) -> torch.Tensor:
    """faces (F, 3) -> unique undirected edges (E, 2) int64."""
    e = torch.cat((faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]), 0).long()
    e = torch.sort(e, dim=1).values
    return torch.unique(e, dim=0)


def uniform_laplacian(verts: torch.Tensor, edge_index: torch.Tensor) -> torch.Tensor:
    """verts (B, V, 3), edges (E, 2) -> (B, V, 3) vertex minus the mean of its neighbours."""
    b, v, _ = verts.shape
    i, j = edge_index[:, 0], edge_index[:, 1]
    summed = torch.zeros_like(verts).index_add(1, i, verts[:, j]).index_add(1, j, verts[:, i])
    deg = torch.zeros(v, dtype=verts.dtype, device=verts.device).index_add(
        0, torch.cat((i, j)), torch.ones(2 * len(i), dtype=verts.dtype, device=verts.device)
    )
    return verts - summed / deg.clamp(min=1).view(1, v, 1)


def laplacian_loss(verts: torch.Tensor, edge_index: torch.Tensor) -> torch.Tensor:
    """Mean squared norm of the uniform Laplacian."""
    return uniform_laplacian(verts, edge_index).square().sum(-1).mean()


def edge_length_loss(verts: torch.Tensor, edge_index: torch.Tensor) -> torch.Tensor:
    """Variance of edge lengths relative to their mean squared (keeps triangles even)."""
    d = (verts[:, edge_index[:, 0]] - verts[:, edge_index[:, 1]]).norm(dim=-1)
    return ((d - d.mean(dim=1, keepdim=True)) ** 2).mean() / d.mean().detach().clamp(min=1e-12) ** 2

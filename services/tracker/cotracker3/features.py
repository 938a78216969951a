"""Sampling and embeddings of CoTracker3: feature patches around points, the 4D correlation's inputs, the
displacement encoding and the sin-cos time embedding.

Conventions (those of the official checkpoints, which the weights depend on):
- Coordinates are (x, y) in feature-map pixels of the level sampled; frames are indexed (t).
- A patch of radius ``r`` has ``(2r + 1)**2`` samples ordered x offset first: sample ``k = i * (2r + 1) + j`` lies at
  ``(x + i - r, y + j - r)``. ``corr_mlp``'s 2401 inputs are ordered (current patch, query patch) in that order.
- Sampling is bilinear (trilinear across frames for the query patches) with corners aligned and border padding.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def patch_offsets(radius: int, device: torch.device | None = None) -> torch.Tensor:
    """((2r + 1)**2, 2) float32 (dx, dy) offsets, x offset varying slowest (see the module docstring)."""
    d = torch.arange(-radius, radius + 1, dtype=torch.float32, device=device)
    dx, dy = torch.meshgrid(d, d, indexing="ij")
    return torch.stack([dx, dy], dim=-1).reshape(-1, 2)


def _normalise(coords: torch.Tensor, sizes: tuple[int, ...]) -> torch.Tensor:
    """Pixel coordinates (last axis ordered like ``sizes``) to grid_sample's [-1, 1] with corners aligned."""
    scale = torch.tensor([2.0 / max(s - 1, 1) for s in sizes], dtype=coords.dtype, device=coords.device)
    return coords * scale - 1


def sample_patches(fmaps: torch.Tensor, coords: torch.Tensor, radius: int) -> torch.Tensor:
    """Patches of every frame's feature map around that frame's points.

    fmaps: (B, T, C, H, W); coords: (B, T, N, 2) (x, y) pixels of these maps. Returns (B, T, N, P, C) with
    P = (2r + 1)**2 in the patch order of :func:`patch_offsets`."""
    B, T, C, H, W = fmaps.shape
    N = coords.shape[2]
    pts = coords[:, :, :, None, :] + patch_offsets(radius, coords.device)  # B T N P 2
    grid = _normalise(pts.reshape(B * T, N, -1, 2), (W, H))
    out = F.grid_sample(fmaps.reshape(B * T, C, H, W), grid, align_corners=True, padding_mode="border")
    return out.view(B, T, C, N, -1).permute(0, 1, 3, 4, 2)  # B T N P C


def query_patches(fmaps: torch.Tensor, frames: torch.Tensor, coords: torch.Tensor, radius: int) -> torch.Tensor:
    """Patches around each query point in its own frame.

    fmaps: (B, T, C, H, W); frames: (B, N) frame of each query (integer valued); coords: (B, N, 2) (x, y) pixels of
    these maps. Returns (B, N, P, C), patch order of :func:`patch_offsets`."""
    T, H, W = fmaps.shape[1], fmaps.shape[3], fmaps.shape[4]
    offsets = patch_offsets(radius, coords.device)
    xy = coords[:, :, None, :] + offsets  # B N P 2
    t = frames.to(coords.dtype)[:, :, None, None].expand(-1, -1, offsets.shape[0], 1)
    grid = _normalise(torch.cat([xy, t], dim=-1), (W, H, T))  # (x, y, t): grid_sample's order for (T, H, W)
    out = F.grid_sample(
        fmaps.permute(0, 2, 1, 3, 4), grid[:, :, :, None, :], align_corners=True, padding_mode="border"
    )  # B C N P 1
    return out[..., 0].permute(0, 2, 3, 1)


def correlation(patches: torch.Tensor, support: torch.Tensor) -> torch.Tensor:
    """The 4D correlation: every sample of each current patch against every sample of its query patch.

    patches: (B, T, N, P, C); support: (B, N, P, C). Returns (B, T, N, P * P), current sample index first."""
    corr = patches @ support[:, None].transpose(-1, -2)  # B T N P P
    return corr.flatten(-2)


def displacement_encoding(coords: torch.Tensor, scale: tuple[float, float], degrees: int = 10) -> torch.Tensor:
    """The encoding of each point's motion to the next and from the previous frame.

    coords: (B, T, N, 2) feature pixels; ``scale`` (x, y) divides the displacements. Returns (B, T, N, 4 + 8 * degrees):
    the 4 numbers ``d = (x_t - x_{t+1}, y_t - y_{t+1}, x_t - x_{t-1}, y_t - y_{t-1}) / scale`` (zero at the ends),
    then ``sin(2^k d)`` and then ``sin(2^k d + pi/2)``, each ordered by k first, then by the 4 numbers."""
    fwd = F.pad(coords[:, :-1] - coords[:, 1:], (0, 0, 0, 0, 0, 1))
    bwd = F.pad(coords[:, 1:] - coords[:, :-1], (0, 0, 0, 0, 1, 0))
    s = torch.tensor(scale, dtype=coords.dtype, device=coords.device)
    d = torch.cat([fwd / s, bwd / s], dim=-1)
    freqs = 2.0 ** torch.arange(degrees, dtype=coords.dtype, device=coords.device)
    db = (d[..., None, :] * freqs[:, None]).flatten(-2)
    return torch.cat([d, torch.sin(torch.cat([db, db + 0.5 * math.pi], dim=-1))], dim=-1)


def time_embedding(length: int, dim: int) -> torch.Tensor:
    """(1, length, dim) float32 sin-cos embedding of frames 0..length-1: ``[sin(t w_i), cos(t w_i)]`` with
    ``w_i = 10000^(-i / (dim / 2))``, computed in float64."""
    omega = 1.0 / 10000 ** (torch.arange(dim // 2, dtype=torch.float64) / (dim / 2.0))
    angles = torch.arange(length, dtype=torch.float64)[:, None] * omega[None]
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=1)[None].float()


def resample_time_embedding(emb: torch.Tensor, length: int) -> torch.Tensor:
    """``emb`` (1, L, D) linearly resampled to (1, length, D) (corners not aligned); itself when L == length."""
    if emb.shape[1] == length:
        return emb
    return F.interpolate(emb.float().permute(0, 2, 1), size=length, mode="linear").permute(0, 2, 1)

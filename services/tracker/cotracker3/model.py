"""CoTracker3's core models. Both refine every point's track over a window of frames by iterated 4D-correlation
lookups and transformer updates; they differ in how they cover a video: :class:`OfflineModel` in one window of
all its frames, :class:`OnlineModel` (:mod:`services.tracker.cotracker3.online`) in sliding windows.

Inputs and outputs of both, like the official models': ``video`` (B, T, 3, H, W) float, values 0..255, H and W
multiples of 4; ``queries`` (B, N, 3) as (t, x, y), t a frame index and (x, y) pixels of the video; returns
``tracks`` (B, T, N, 2) pixels, ``vis`` and ``conf`` (B, T, N) probabilities."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from services.tracker.cotracker3.blocks import Mlp
from services.tracker.cotracker3.encoder import Encoder, l2_normalise
from services.tracker.cotracker3.features import (
    correlation,
    displacement_encoding,
    query_patches,
    resample_time_embedding,
    sample_patches,
    time_embedding,
)
from services.tracker.cotracker3.updateformer import UpdateFormer

FNET_CHUNK = 32  # frames encoded at a time
CORR_CHUNK = 8192  # (frame, point) pairs correlated at a time, to bound the memory of the patch samples


@dataclass(frozen=True)
class ModelConfig:
    """The hyperparameters of the official CoTracker3 checkpoints; ``window_len`` is 60 for the offline ones
    and 16 for the online ones."""

    window_len: int = 60
    stride: int = 4
    corr_radius: int = 3
    corr_levels: int = 4
    latent_dim: int = 128
    hidden: int = 384
    heads: int = 8
    depth: int = 3
    virtual_tracks: int = 64
    model_resolution: tuple[int, int] = (384, 512)  # (H, W): the displacement encoding's scale

    @property
    def patch(self) -> int:
        return (2 * self.corr_radius + 1) ** 2

    @property
    def input_dim(self) -> int:
        """Token size: visibility and confidence logits, the correlation embeddings, the displacement encoding."""
        return 2 + 256 * self.corr_levels + 84


class CoTrackerBase(nn.Module):
    """Weights and the per-window refinement shared by the offline and online models."""

    time_emb: torch.Tensor  # (1, window_len, input_dim) buffer

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = c = config
        self.register_buffer("time_emb", time_embedding(c.window_len, c.input_dim))
        self.fnet = Encoder(c.latent_dim, c.stride)
        self.updateformer = UpdateFormer(c.input_dim, c.hidden, c.heads, c.depth, 4.0, c.virtual_tracks)
        self.corr_mlp = Mlp(c.patch * c.patch, 384, 256)

    @property
    def window_len(self) -> int:
        return self.config.window_len

    def pyramid(self, video: torch.Tensor) -> list[torch.Tensor]:
        """``video`` (B, T, 3, H, W) in [-1, 1] -> the L2-normalised feature maps (B, T, C, H/4, W/4) and their
        ``corr_levels - 1`` successive 2x2 average poolings."""
        B, T = video.shape[:2]
        frames = video.reshape(B * T, *video.shape[2:])
        fmaps = torch.cat([self.fnet(frames[i : i + FNET_CHUNK]) for i in range(0, B * T, FNET_CHUNK)])
        level = l2_normalise(fmaps).to(video.dtype)
        levels = [level]
        for _ in range(self.config.corr_levels - 1):
            level = nn.functional.avg_pool2d(level, 2, stride=2)
            levels.append(level)
        return [lv.view(B, T, *lv.shape[1:]) for lv in levels]

    def support(self, levels: list[torch.Tensor], frames: torch.Tensor, coords: torch.Tensor) -> list[torch.Tensor]:
        """Per level, (B, N, P, C) feature patches around the queries, ``coords`` (B, N, 2) in level-0 feature
        pixels, in their ``frames`` (B, N)."""
        r = self.config.corr_radius
        return [query_patches(lv, frames, coords / 2**i, r) for i, lv in enumerate(levels)]

    def correlation_embedding(
        self, levels: list[torch.Tensor], support: list[torch.Tensor], coords: torch.Tensor
    ) -> torch.Tensor:
        """(B, T, N, 256 * levels): ``corr_mlp`` of each level's 4D correlation around ``coords`` (B, T, N, 2)."""
        T, N = coords.shape[1:3]
        step = max(1, CORR_CHUNK // max(N, 1))
        out = []
        for i, (lv, sup) in enumerate(zip(levels, support, strict=True)):
            chunks = []
            for t in range(0, T, step):
                patches = sample_patches(lv[:, t : t + step], coords[:, t : t + step] / 2**i, self.config.corr_radius)
                corr = correlation(patches, sup)
                chunks.append(self.corr_mlp(corr.reshape(-1, corr.shape[-1])).view(*corr.shape[:3], -1))
            out.append(torch.cat(chunks, dim=1))
        return torch.cat(out, dim=-1)

    def refine(
        self,
        levels: list[torch.Tensor],
        support: list[torch.Tensor],
        coords: torch.Tensor,
        vis: torch.Tensor,
        conf: torch.Tensor,
        iters: int,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``iters`` updates of ``coords`` (B, T, N, 2) feature pixels and the logits ``vis``, ``conf`` (B, T, N)
        over the window of ``levels``; returns the three updated."""
        c = self.config
        scale = (c.model_resolution[1] / c.stride, c.model_resolution[0] / c.stride)
        T = coords.shape[1]
        for _ in range(iters):
            coords = coords.detach()
            parts = [vis[..., None], conf[..., None], self.correlation_embedding(levels, support, coords)]
            parts.append(displacement_encoding(coords, scale))
            tokens = torch.cat(parts, dim=-1).permute(0, 2, 1, 3)  # B N T D
            tokens = tokens + resample_time_embedding(self.time_emb, T).to(tokens.dtype)[:, None]
            delta = self.updateformer(tokens).permute(0, 2, 1, 3)  # B T N 4
            coords = coords + delta[..., :2]
            vis = vis + delta[..., 2]
            conf = conf + delta[..., 3]
        return coords, vis, conf

    def forward(
        self, video: torch.Tensor, queries: torch.Tensor, iters: int = 4
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """See the module docstring."""
        if video.ndim != 5 or video.shape[2] != 3:
            raise ValueError(f"video must be (B, T, 3, H, W), got {tuple(video.shape)}")
        s = self.config.stride
        if video.shape[-2] % s or video.shape[-1] % s:
            raise ValueError(f"video height and width must be multiples of {s}, got {tuple(video.shape[-2:])}")
        if queries.ndim != 3 or queries.shape[-1] != 3 or queries.shape[0] != video.shape[0]:
            raise ValueError(f"queries must be (B, N, 3) as (t, x, y), got {tuple(queries.shape)}")
        return self.track(self.pyramid(2 * (video / 255.0) - 1.0), queries, iters)

    def track(
        self, levels: list[torch.Tensor], queries: torch.Tensor, iters: int = 4
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`forward` from the video's :meth:`pyramid` (the encoder works frame by frame: the pyramid of
        the reversed video is this one's reversed)."""
        raise NotImplementedError

    def query_coords(self, queries: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N) query frames (long) and (B, N, 2) query coordinates in feature pixels."""
        return queries[..., 0].long(), queries[..., 1:].float() / self.config.stride


class OfflineModel(CoTrackerBase):
    """One window over all frames (memory grows with T); the time embedding is resampled to T."""

    def track(
        self, levels: list[torch.Tensor], queries: torch.Tensor, iters: int = 4
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        frames, coords0 = self.query_coords(queries)
        B, T = levels[0].shape[:2]
        N = queries.shape[1]
        support = self.support(levels, frames, coords0)
        coords = coords0[:, None].expand(B, T, N, 2).float()
        zeros = torch.zeros((B, T, N), device=queries.device)
        coords, vis, conf = self.refine(levels, support, coords, zeros, zeros, iters)
        return coords * self.config.stride, torch.sigmoid(vis), torch.sigmoid(conf)

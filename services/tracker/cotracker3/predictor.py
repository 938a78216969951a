"""The offline predictor around a CoTracker3 core model, like the official ``CoTrackerPredictor`` with query
points: the video is resized to the model resolution, 6x6 support points are tracked with the queries, and the
tracks are brought back to the video's pixels."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from services.tracker.cotracker3.model import CoTrackerBase

ITERS = 6
VISIBLE = 0.9  # visibility probability above which a point counts as visible
SUPPORT_GRID = 6


def grid_points(size: int, extent: tuple[int, int]) -> torch.Tensor:
    """(size * size, 2) (x, y) points of a regular grid over an image of ``extent`` (H, W), row-major, with a
    margin of W / 64 px."""
    h, w = extent
    margin = w / 64
    ys = torch.linspace(margin, h - margin, size)
    xs = torch.linspace(margin, w - margin, size)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy], dim=-1).reshape(-1, 2)


class Predictor:
    """``predictor(video, queries, backward_tracking=False) -> (tracks, visible)``.

    video: (B, T, 3, H, W) float, values 0..255, any H and W; queries: (B, N, 3) as (t, x, y) in the video's
    pixels. Returns tracks (B, T, N, 2) float pixels and visible (B, T, N) bool (visibility > 0.9). At its query
    frame a point is its query, visible. Without ``backward_tracking`` the frames before a query's are whatever
    the model makes of them; with it they come from a second pass over the time-reversed video."""

    def __init__(self, model: CoTrackerBase) -> None:
        self.model = model.eval()
        self.resolution = model.config.model_resolution

    @torch.no_grad()
    def __call__(
        self, video: torch.Tensor, queries: torch.Tensor, backward_tracking: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if video.ndim != 5 or video.shape[2] != 3:
            raise ValueError(f"video must be (B, T, 3, H, W), got {tuple(video.shape)}")
        if queries.ndim != 3 or queries.shape[-1] != 3 or queries.shape[0] != video.shape[0]:
            raise ValueError(f"queries must be (B, N, 3) as (t, x, y), got {tuple(queries.shape)}")
        B, T, _, H, W = video.shape
        N = queries.shape[1]
        h, w = self.resolution
        video = F.interpolate(video.reshape(B * T, 3, H, W).float(), (h, w), mode="bilinear", align_corners=True)
        video = video.reshape(B, T, 3, h, w)
        to_model = queries.new_tensor([(w - 1) / (W - 1), (h - 1) / (H - 1)])
        queries = torch.cat([queries[..., :1], queries[..., 1:] * to_model], dim=-1)
        grid = grid_points(SUPPORT_GRID, self.resolution).to(queries)
        grid = torch.cat([torch.zeros_like(grid[:, :1]), grid], dim=-1).expand(B, -1, -1)
        all_queries = torch.cat([queries, grid], dim=1)
        levels = self.model.pyramid(2 * (video / 255.0) - 1.0)
        tracks, vis, _ = self.model.track(levels, all_queries, ITERS)
        if backward_tracking:
            tracks, vis = self._backward(levels, all_queries, tracks, vis)
        tracks, visible = tracks[:, :, :N].clone(), vis[:, :, :N] > VISIBLE
        t = queries[..., 0].long()  # B N
        b, n = torch.meshgrid(torch.arange(B), torch.arange(N), indexing="ij")
        tracks[b, t, n] = queries[..., 1:]
        visible[b, t, n] = True
        return tracks / to_model, visible

    def _backward(
        self, levels: list[torch.Tensor], queries: torch.Tensor, tracks: torch.Tensor, vis: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``tracks`` and ``vis`` with the frames before each query frame taken from the reversed video's pass
        (over the reversed feature pyramid ``levels``: the encoder works frame by frame)."""
        T = levels[0].shape[1]
        flipped = torch.cat([T - 1 - queries[..., :1], queries[..., 1:]], dim=-1)
        back_tracks, back_vis, _ = self.model.track([lv.flip(1) for lv in levels], flipped, ITERS)
        before = torch.arange(T, device=queries.device)[None, :, None] < queries[:, None, :, 0]  # B T N
        tracks = torch.where(before[..., None], back_tracks.flip(1), tracks)
        vis = torch.where(before, back_vis.flip(1), vis)
        return tracks, vis

"""CoTracker3's online model over a whole video: windows of ``window_len`` frames S, moved by S/2.

Like the official model: the video is padded with copies of its last frame; the query patches come from the
whole video, and in each window those of points queried after its end are zeroed; from the second window on,
the first S/2 frames of the points queried before ``start + S/2`` start from the previous window's results, the
other S/2 from the last of them; every point takes part in the transformer's attention, queried yet or not."""

from __future__ import annotations

import torch

from services.tracker.cotracker3.model import CoTrackerBase


class OnlineModel(CoTrackerBase):
    """See the module docstring; inputs and outputs as in :mod:`services.tracker.cotracker3.model`."""

    def track(
        self, levels: list[torch.Tensor], queries: torch.Tensor, iters: int = 4
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        frames, coords0 = self.query_coords(queries)
        B, T = levels[0].shape[:2]
        N = queries.shape[1]
        S = self.window_len
        step = S // 2
        pad = (S - T % S) % S  # copies of the last frame, whose features are those of the last frame
        if pad:
            levels = [torch.cat([lv, lv[:, -1:].expand(-1, pad, -1, -1, -1)], dim=1) for lv in levels]
        support = self.support(levels, frames, coords0)
        coords_out = torch.zeros((B, T, N, 2), device=queries.device)
        vis_out = torch.zeros((B, T, N), device=queries.device)
        conf_out = torch.zeros((B, T, N), device=queries.device)
        windows = (T - S + step - 1) // step + 1
        for start in range(0, step * windows, step):
            coords = coords0[:, None].expand(B, S, N, 2).float()
            vis = torch.zeros((B, S, N), device=queries.device)
            conf = torch.zeros((B, S, N), device=queries.device)
            if start > 0:
                known = (frames < start + S - step)[:, None, :]  # B 1 N
                prev = coords_out[:, start : start + S - step] / self.config.stride
                coords = torch.where(known[..., None], _carry(prev, S), coords)
                vis = torch.where(known, _carry(vis_out[:, start : start + S - step], S), vis)
                conf = torch.where(known, _carry(conf_out[:, start : start + S - step], S), conf)
            queried = (frames < start + S).to(levels[0].dtype)[:, :, None, None]  # B N 1 1
            window = [lv[:, start : start + S] for lv in levels]
            coords, vis, conf = self.refine(window, [s * queried for s in support], coords, vis, conf, iters)
            kept = min(T - start, S)
            coords_out[:, start : start + kept] = coords[:, :kept] * self.config.stride
            vis_out[:, start : start + kept] = vis[:, :kept]
            conf_out[:, start : start + kept] = conf[:, :kept]
        return coords_out, torch.sigmoid(vis_out), torch.sigmoid(conf_out)


def _carry(prev: torch.Tensor, length: int) -> torch.Tensor:
    """``prev`` (B, K, ...) extended to ``length`` frames by repeating its last frame."""
    tail = prev[:, -1:].expand(-1, length - prev.shape[1], *prev.shape[2:])
    return torch.cat([prev, tail], dim=1)

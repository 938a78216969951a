"""CoTracker3's update transformer: per-(point, frame) tokens to coordinate, visibility and confidence updates,
alternating attention along time (per track) and across tracks (per frame, through 64 learned virtual tracks)."""

from __future__ import annotations

import torch
from torch import nn

from services.tracker.cotracker3.blocks import AttnBlock, CrossAttnBlock


class UpdateFormer(nn.Module):
    """(B, N, T, input_dim) tokens -> (B, N, T, 4): (dx, dy) in feature pixels, then the visibility and
    confidence logit updates.

    Each of ``depth`` rounds: self-attention along T for every track (points and virtual tracks); then, per frame,
    the virtual tracks attend to the points, to each other, and the points attend to the virtual tracks."""

    def __init__(
        self,
        input_dim: int = 1110,
        hidden: int = 384,
        heads: int = 8,
        depth: int = 3,
        mlp_ratio: float = 4.0,
        virtual_tracks: int = 64,
    ) -> None:
        super().__init__()
        self.input_transform = nn.Linear(input_dim, hidden)
        self.flow_head = nn.Linear(hidden, 2)
        self.vis_conf_head = nn.Linear(hidden, 2)
        self.virual_tracks = nn.Parameter(torch.zeros(1, virtual_tracks, 1, hidden))  # the checkpoints' spelling
        self.time_blocks = nn.ModuleList(AttnBlock(hidden, heads, mlp_ratio) for _ in range(depth))
        self.space_virtual_blocks = nn.ModuleList(AttnBlock(hidden, heads, mlp_ratio) for _ in range(depth))
        self.space_point2virtual_blocks = nn.ModuleList(
            CrossAttnBlock(hidden, hidden, heads, mlp_ratio) for _ in range(depth)
        )
        self.space_virtual2point_blocks = nn.ModuleList(
            CrossAttnBlock(hidden, hidden, heads, mlp_ratio) for _ in range(depth)
        )

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        B, N, T, _ = tokens.shape
        x = self.input_transform(tokens)
        x = torch.cat([x, self.virual_tracks.expand(B, -1, T, -1)], dim=1)
        M = x.shape[1]
        for time_block, virtual2point, virtual, point2virtual in zip(
            self.time_blocks,
            self.space_virtual2point_blocks,
            self.space_virtual_blocks,
            self.space_point2virtual_blocks,
            strict=True,
        ):
            x = time_block(x.reshape(B * M, T, -1)).view(B, M, T, -1)
            space = x.permute(0, 2, 1, 3).reshape(B * T, M, -1)
            points, virt = space[:, :N], space[:, N:]
            virt = virtual(virtual2point(virt, points))
            points = point2virtual(points, virt)
            x = torch.cat([points, virt], dim=1).view(B, T, M, -1).permute(0, 2, 1, 3)
        x = x[:, :N]
        return torch.cat([self.flow_head(x), self.vis_conf_head(x)], dim=-1)

"""The deterministic, implementation-independent random CoTracker3 state_dict of the golden fixture
(tests/fixtures/cotracker3/README.md), built from the official key and shape lists."""

from __future__ import annotations

from pathlib import Path

import numpy as np

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "cotracker3"
GOLDEN = FIXTURES / "cotracker3_golden_82e02e8.npz"
SMALL_OUTPUT = ("attn.to_out.weight", "cross_attn.to_out.weight", "mlp.fc2.weight")
SMALL_HEADS = ("updateformer.flow_head.weight", "updateformer.vis_conf_head.weight")


def official_shapes(kind: str) -> dict[str, tuple[int, ...]]:
    """Key -> shape of the official ``kind`` ("offline" or "online") state_dict, in the official order."""
    rows = (FIXTURES / f"cotracker3_state_dict_keys_{kind}.tsv").read_text().splitlines()
    shapes = {}
    for row in rows:
        key, shape = row.split("\t")
        shapes[key] = tuple(int(s) for s in shape.strip("()").split(",") if s.strip())
    return shapes


def random_state_dict(shapes: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray]:
    """float32 arrays for every key but ``time_emb``, drawn in sorted key order from PCG64(1234)."""
    rng = np.random.Generator(np.random.PCG64(1234))
    out = {}
    for key in sorted(shapes):
        if key == "time_emb":
            continue
        shape = shapes[key]
        z = rng.standard_normal(shape)
        if key == "updateformer.virual_tracks":
            value = z
        elif key.endswith("norm_context.weight"):
            value = 1 + 0.1 * z
        elif len(shape) == 1:
            value = 0.1 * z
        else:
            value = z / np.sqrt(np.prod(shape[1:]))
            if key.startswith("updateformer.") and key.endswith(SMALL_OUTPUT):
                value = value * 0.2
            if key in SMALL_HEADS:
                value = value * 0.2
        out[key] = value.astype(np.float32)
    return out

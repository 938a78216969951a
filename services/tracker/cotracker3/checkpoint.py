"""Building CoTracker3 models and loading the official checkpoints into them (``scaled_offline.pth``,
``scaled_online.pth`` and the ``baseline_*`` ones of facebookresearch/co-tracker): a state_dict, plain or under a
``model`` key, loaded strictly. The window length comes from the ``time_emb`` buffer, (1, window_len, 1110).
Nothing is ever downloaded."""

from __future__ import annotations

import pickle
from collections.abc import Mapping
from pathlib import Path

import torch

from services.tracker.cotracker3.model import CoTrackerBase, ModelConfig, OfflineModel
from services.tracker.cotracker3.online import OnlineModel
from services.tracker.interface import TrackerError

ONLINE_WINDOW = 16  # the official online checkpoints' window length; the offline ones have 60


class CheckpointError(TrackerError):
    """A checkpoint that cannot be loaded: missing, unreadable, or not a CoTracker3 state_dict; names why."""


def build_model(offline: bool, window_len: int) -> CoTrackerBase:
    """A CoTracker3 core model with the official checkpoints' layout (random weights until loaded)."""
    if window_len < 2:
        raise ValueError(f"window_len must be at least 2, got {window_len}")
    config = ModelConfig(window_len=window_len)
    return OfflineModel(config) if offline else OnlineModel(config)


def read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    """The state_dict in the file ``path`` (a plain one or the one under ``model``), tensors on the CPU."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found (weights are never downloaded: give a local file)")
    try:
        sd = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError) as exc:
        raise CheckpointError(f"{path} is not a readable torch checkpoint: {exc}") from exc
    if isinstance(sd, Mapping) and "model" in sd and isinstance(sd["model"], Mapping):
        sd = sd["model"]
    if not isinstance(sd, Mapping) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise CheckpointError(f"{path} holds no state_dict of tensors (nor one under 'model')")
    return dict(sd)


def window_len_of(sd: Mapping[str, torch.Tensor], source: str = "the state_dict") -> int:
    """The window length a state_dict was trained with, from its ``time_emb`` (1, window_len, D)."""
    emb = sd.get("time_emb")
    if emb is None:
        raise CheckpointError(f"{source} has no 'time_emb' buffer: not a CoTracker3 checkpoint")
    if emb.ndim != 3 or emb.shape[0] != 1 or emb.shape[1] < 2:
        raise CheckpointError(f"{source}: 'time_emb' should be (1, window_len, D), got {tuple(emb.shape)}")
    return int(emb.shape[1])


def check_state_dict(model: torch.nn.Module, sd: Mapping[str, torch.Tensor], source: str = "the state_dict") -> None:
    """:class:`CheckpointError` naming the missing and unexpected keys and the wrong shapes, if any."""
    want = model.state_dict()
    problems = []
    if missing := sorted(set(want) - set(sd)):
        problems.append(f"{len(missing)} missing keys ({_few(missing)})")
    if unexpected := sorted(set(sd) - set(want)):
        problems.append(f"{len(unexpected)} unexpected keys ({_few(unexpected)})")
    wrong = [
        f"{k} is {tuple(sd[k].shape)}, expected {tuple(v.shape)}"
        for k, v in want.items()
        if k in sd and sd[k].shape != v.shape
    ]
    if wrong:
        problems.append(f"{len(wrong)} wrong shapes ({_few(wrong)})")
    if problems:
        raise CheckpointError(f"{source} is not a CoTracker3 state_dict: " + "; ".join(problems))


def load_model(path: Path, offline: bool | None = None) -> CoTrackerBase:
    """The model of the checkpoint ``path``, in eval mode on the CPU. ``offline`` None: the online model when
    the window length is 16 (``scaled_online.pth``), else the offline one."""
    sd = read_state_dict(path)
    window_len = window_len_of(sd, str(path))
    model = build_model(window_len != ONLINE_WINDOW if offline is None else offline, window_len)
    check_state_dict(model, sd, str(path))
    model.load_state_dict(sd, strict=True)
    return model.eval()


def _few(items: list[str], n: int = 3) -> str:
    return ", ".join(items[:n]) + (", ..." if len(items) > n else "")

"""CoTracker3 (Karaev et al., 2024) in PyTorch, written from a description of the official model so that its
checkpoints load: the offline and online core models, the offline predictor, checkpoint loading, and the
``cotracker3`` tracker backend (:mod:`services.tracker.cotracker3.backend`). Importing this package imports torch;
nothing outside it does."""

from services.tracker.cotracker3.checkpoint import CheckpointError, build_model, load_model, read_state_dict
from services.tracker.cotracker3.model import CoTrackerBase, ModelConfig, OfflineModel
from services.tracker.cotracker3.online import OnlineModel
from services.tracker.cotracker3.predictor import Predictor

__all__ = [
    "CheckpointError",
    "CoTrackerBase",
    "ModelConfig",
    "OfflineModel",
    "OnlineModel",
    "Predictor",
    "build_model",
    "load_model",
    "read_state_dict",
]

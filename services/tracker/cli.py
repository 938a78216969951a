"""``obik track``."""

from __future__ import annotations

import argparse
import sys

from services.errors import CliError
from services.tracker.pipeline import TrackConfig, track_dataset
from shared.dataset import Dataset
from shared.progress import Progress
from shared.tracks import save_tracks


def track(args: argparse.Namespace) -> int:
    try:
        dataset = Dataset.open(args.dataset)
        frames = dataset.frame_range(args.frames)
        config = TrackConfig(backend=args.tracker, points_per_camera=args.points, checkpoint=args.checkpoint)
        with Progress("tracking cameras", sys.stderr) as bar:
            tracks = track_dataset(dataset, config, frames, bar.update)
        save_tracks(args.out, tracks)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    print(args.out)
    return 0

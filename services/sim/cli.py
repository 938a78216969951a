"""``obik sim record``: the dataset's path on stdout; on stderr how far each joint moved (radians or metres,
and pixels in the rig's images, with a warning where that is below what learning needs), what the recording will
not show as learning needs it (:mod:`services.sim.notes`) and the progress."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from services.errors import CliError
from services.sim.notes import notes
from services.sim.recorder import record as record_dataset
from services.sim.simulator import SimConfig, Simulation
from shared.progress import Progress


def record(args: argparse.Namespace) -> int:
    config = SimConfig(
        mjcf=args.mjcf,
        rig=args.rig,
        mjcf_cameras=args.mjcf_cameras,
        trajectory=args.trajectory,
        frames=args.frames,
        seed=args.seed,
        width=args.width,
        height=args.height,
        depth_noise=args.depth_noise,
        rgb_noise=args.rgb_noise,
        shadows=args.shadows,
        reflections=args.reflections,
        texture=not args.no_texture,
    )
    try:
        sim = Simulation.prepare(config)
        if np.ptp(sim.qpos, axis=0).any():  # a static recording moves nothing: no joint to report
            sys.stderr.write("".join(f"excitation: {m.describe()}\n" for m in sim.motions))
        sys.stderr.write("".join(f"{line}\n" for line in notes(sim, excitation=False)))
        with Progress("rendering", sys.stderr) as bar:
            try:
                out = record_dataset(sim, args.out, bar.update)
            except OSError as exc:
                raise CliError(f"cannot write the recording {args.out}: {exc.strerror or exc}") from exc
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    print(out)
    return 0

"""``obik demo``: the product end to end on the built-in scene, over a local stack."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from services import stack


def run_demo(args: argparse.Namespace) -> int:
    run_dir = Path(tempfile.mkdtemp(prefix="obik-demo-"))
    cfg = stack.StackConfig(run_dir=run_dir)
    print("starting the local stack ...", file=sys.stderr)
    stack.up(cfg)
    try:
        for name, pid, alive in stack.status(cfg):
            print(f"{name:<10} pid {pid}  {'alive' if alive else 'absent'}")
    finally:
        stack.down(cfg)
    return 0

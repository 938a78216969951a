"""`obik demo --mjcf FILE` as a user runs it on a zoo mechanism: the local stack, the learning run over the bus,
the held-out recording in the learning run's rig, the printed structure and joint errors. Small images and a
short excitation (SIM_WIDTH/SIM_HEIGHT reach the sim service through the stack's environment)."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from services.sim.scene import zoo_mjcf
from services.structure.store import ModelStore
from shared.rig import load_rig

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_demo_on_a_zoo_mjcf_learns_the_mechanism_and_prints_its_joint_errors(tmp_path):
    out = tmp_path / "demo"
    run = subprocess.run(
        [sys.executable, "-m", "services.cli", "demo", "--mjcf", str(zoo_mjcf("planar2r")), "--frames", "40"]
        + ["--out", str(out)],
        capture_output=True,
        text=True,
        timeout=180,
        env={**os.environ, "SIM_WIDTH": "320", "SIM_HEIGHT": "240"},
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert "planar2r.xml" in run.stderr

    model = ModelStore(out / "model").load()
    assert [j["type"] for j in model.doc["joints"]] == ["revolute", "revolute"]
    rig = load_rig(out / "rig.yaml")
    assert [(c.width, c.height) for c in rig] == [(320, 240)] * len(rig)
    assert [c["id"] for c in model.doc["cameras"]] == [c.id for c in rig]

    # joint, type, bodies, axis, true joint, axis error (deg), held-out median and p95
    row = re.compile(
        r"^(joint_\d)\s+revolute\s+\S+\s+\[[^]]*\]\s+(\w+)\s+([\d.]+)\s+([\d.]+) deg\s+([\d.]+) deg$", re.M
    )
    rows = {m.group(1): m for m in row.finditer(run.stdout)}
    assert sorted(rows) == ["joint_1", "joint_2"], run.stdout
    assert {m.group(2) for m in rows.values()} == {"shoulder", "elbow"}, run.stdout
    for m in rows.values():
        assert float(m.group(3)) < 2.0 and float(m.group(4)) < 1.0, m.group(0)
    assert "all matched joints: median" in run.stdout
    assert "not estimated 0%" in run.stdout

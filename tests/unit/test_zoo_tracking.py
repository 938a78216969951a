"""bench.zoo_tracking's figures per link against known errors, and a kept run learned and judged."""

import json

import numpy as np
import pytest

from bench import zoo_tracking
from bench.zoo_tracking import link_quality
from shared.rig import Camera
from shared.tracks import Tracks3D

T, NAMES = 10, ["world", "arm", "tool"]


def _camera() -> Camera:
    K = [[500, 0, 320], [0, 500, 240], [0, 0, 1]]
    return Camera.create("cam0", 640, 480, K, np.eye(4))  # at the origin, looking along +z


def test_each_link_gets_its_own_tracks_errors_and_seen_share():
    rng = np.random.default_rng(0)
    link = np.array([0, 0, 1, 1, 1, 2, 2, -1])
    N = len(link)
    true_points = np.concatenate([rng.uniform(-0.2, 0.2, (T, N, 2)), np.full((T, N, 1), 1.0)], axis=-1)
    true_uv = rng.uniform(50, 400, (T, N, 2))
    truly = np.ones((T, N), bool)
    points, uv = true_points.copy(), true_uv.copy()
    points[:, link == 1, 2] += 0.003  # the arm's tracks 3 mm too deep, on the camera's axis
    uv[:, link == 2, 0] += 5.0  # the tool's 5 px off
    seen = np.ones((T, N), bool)
    seen[5:, link == 2] = False  # and lost after 5 of the 10 frames
    tracks = Tracks3D.create(points.astype(np.float32), seen, np.zeros(N), uv.astype(np.float32))
    got = link_quality(tracks, [_camera()], (true_points, true_uv, truly, link), NAMES, range(T))
    assert got["world"]["tracks"] == 2 and got["world"]["kept"] == 2
    assert got["world"]["mm_median"] < 1e-3 and got["world"]["px_off_share"] == 0.0
    assert abs(got["arm"]["mm_median"] - 3.0) < 1e-3
    assert abs(got["arm"]["depth_mm_median"] - 3.0) < 1e-3  # positive: too deep
    assert got["tool"]["kept"] == 0 and got["tool"]["seen_share"] == 0.5
    assert abs(got["tool"]["px_median"] - 5.0) < 1e-6 and got["tool"]["px_off_share"] == 1.0


@pytest.mark.slow
def test_a_kept_run_learned_says_whether_its_structure_is_exactly_right(tmp_path, capsys):
    args = ["--only", "planar2r", "--seeds", "1", "--frames", "60", "--static", "12", "--width", "320"]
    args += ["--height", "240", "--keep", str(tmp_path), "--learn"]
    zoo_tracking.main(args)
    (run,) = json.loads(capsys.readouterr().out)["mechanisms"]["planar2r"]["runs"]
    assert run["verdict"]["exactly_right"], run["verdict"]["problems"]
    assert (run["verdict"]["bodies"], run["verdict"]["links"]) == (3, 3)
    kept = [tmp_path / "planar2r-1" / "tracks.npz", tmp_path / "planar2r-1" / "learn" / "ground_truth.json"]
    written = [path.stat().st_mtime_ns for path in kept]

    zoo_tracking.main(args)  # the kept recording and tracks are learned again: the same verdict
    (again,) = json.loads(capsys.readouterr().out)["mechanisms"]["planar2r"]["runs"]
    assert again["verdict"] == run["verdict"]
    assert [path.stat().st_mtime_ns for path in kept] == written  # reused, not recorded or tracked again

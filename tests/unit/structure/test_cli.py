"""`obik learn` / `obik estimate` from tracks files and a dataset: results, bad input, and the last good model kept."""

import json

import numpy as np
import pytest

from services.cli import main
from shared.tracks import Tracks3D, save_tracks
from tests.unit.structure.synthetic import Joint, chain


@pytest.fixture
def good_tracks(tmp_path):
    m = chain([Joint("revolute", (0, 1, 0), (0, 0, 0.15)), Joint("prismatic", (1, 0, 0), amplitude=0.15, cycles=1.3)])
    path = tmp_path / "good.npz"
    save_tracks(path, m.tracks)
    return path, m


def test_learn_then_estimate_from_tracks(tmp_path, good_tracks, capsys):
    path, m = good_tracks
    assert main(["learn", "--tracks", str(path), "--out", str(tmp_path / "model")]) == 0
    doc = json.loads((tmp_path / "model" / "model.json").read_text())
    assert doc["format"] == "obik.model/1"
    assert [j["type"] for j in doc["joints"]] == ["revolute", "prismatic"]
    assert doc["chain"][0] == 0 and doc["bodies"][0]["stationary"]
    capsys.readouterr()
    assert main(["estimate", "--model", str(tmp_path / "model"), "--tracks", str(path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["model_version"] == doc["version"] and len(out["positions"]) == m.tracks.frames
    pos = np.array(out["positions"], float)
    for i in range(2):
        sign = 1.0 if np.sum(pos[:, i] * m.values[:, i]) >= 0 else -1.0
        assert np.max(np.abs(sign * pos[:, i] - m.values[:, i])) < (np.deg2rad(0.5) if i == 0 else 0.002)


def _bad(tmp_path, name, **arrays):
    path = tmp_path / f"{name}.npz"
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (
            lambda p, m: _bad(
                p, "nan", points=np.full((30, 40, 3), np.nan, np.float32), visible=np.ones((30, 40), bool)
            ),
            "too few tracks|fewer than",
        ),
        (
            lambda p, m: _bad(p, "shape", points=np.zeros((30, 40, 3), np.float32), visible=np.ones((30, 41), bool)),
            "visible must be",
        ),
        (
            lambda p, m: _bad(
                p, "still", points=np.repeat(m.tracks.points[:1], 30, 0), visible=np.ones((30, m.tracks.count), bool)
            ),
            "no relative motion",
        ),
        (lambda p, m: _bad(p, "short", points=m.tracks.points[:5], visible=m.tracks.visible[:5]), "too few frames"),
        (lambda p, m: _bad(p, "noarr", foo=np.zeros(3)), "needs arrays"),
        (lambda p, m: p / "missing.npz", "cannot read"),
    ],
)
def test_bad_input_exits_2_and_keeps_the_last_good_model(tmp_path, good_tracks, capsys, make, message):
    import re

    path, m = good_tracks
    model_dir = tmp_path / "model"
    assert main(["learn", "--tracks", str(path), "--out", str(model_dir)]) == 0
    before = {p.name: p.read_bytes() for p in model_dir.iterdir() if p.is_file()}
    capsys.readouterr()
    assert main(["learn", "--tracks", str(make(tmp_path, m)), "--out", str(model_dir)]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and err.strip().count("\n") == 0
    assert {p.name: p.read_bytes() for p in model_dir.iterdir() if p.is_file()} == before


def test_estimate_refuses_tracks_of_another_size(tmp_path, good_tracks, capsys):
    path, m = good_tracks
    assert main(["learn", "--tracks", str(path), "--out", str(tmp_path / "model")]) == 0
    other = tmp_path / "other.npz"
    save_tracks(other, Tracks3D.create(m.tracks.points[:, :10], m.tracks.visible[:, :10]))
    capsys.readouterr()
    assert main(["estimate", "--model", str(tmp_path / "model"), "--tracks", str(other)]) == 2
    assert "10 keypoints, the model has" in capsys.readouterr().err


def test_estimate_without_a_model_names_the_problem(tmp_path, good_tracks, capsys):
    path, _ = good_tracks
    assert main(["estimate", "--model", str(tmp_path / "nothing"), "--tracks", str(path)]) == 2
    assert "no model in" in capsys.readouterr().err


def test_learn_from_a_dataset_checks_the_bodies_against_its_depth_images(tmp_path, image_model, capsys):
    ds, _, _, _ = image_model
    assert main(["learn", str(ds.root), "--out", str(tmp_path / "model")]) == 0
    doc = json.loads((tmp_path / "model" / "model.json").read_text())
    summary = json.loads(capsys.readouterr().out)
    assert summary["diagnostics"] == doc["diagnostics"]
    # every moving surface is carried by a learned body: the shoulder lift moves the whole arm above it as one
    assert not [d for d in doc["diagnostics"] if d["kind"] == "unseen_surface"], doc["diagnostics"]
    assert [j["type"] for j in doc["joints"]] == ["revolute"]

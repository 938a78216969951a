"""The ``cotracker3`` backend around its predictor: long sequences tracked in chained chunks (with a fake
predictor whose tracks are known), and how the pipeline and the CLI ask for it: a checkpoint is required, torch
is optional."""

import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")  # installed by `make setup` (the cotracker extra); skipped without it

from services.cli import main  # noqa: E402
from services.tracker.cotracker3.backend import CoTrackerConfig, CoTrackerTracker  # noqa: E402
from services.tracker.interface import TrackerError  # noqa: E402
from services.tracker.pipeline import TrackConfig, make_tracker  # noqa: E402
from shared.dataset import frame_name, write_depth, write_rgb  # noqa: E402
from shared.rig import Camera, save_rig  # noqa: E402
from tests.unit.tracker.cotracker3_weights import official_shapes, random_state_dict  # noqa: E402

SPEED = 1.5  # px per frame, along x


class FakePredictor:
    """Tracks move by SPEED px per frame in x from where they were queried; frame k of the video is filled
    with the value k, so the fake knows which frames a chunk holds. Point p (its row y = 10 + 5 p) is hidden in
    ``hidden[p]`` (a set of frames)."""

    def __init__(self, hidden: dict[int, set[int]]) -> None:
        self.hidden = hidden
        self.calls: list[tuple[list[int], bool]] = []

    def __call__(self, video, queries, backward_tracking=False):
        k = video[0, :, 0, 0, 0].round().long()  # the frames of the whole sequence in this chunk
        self.calls.append((k.tolist(), backward_tracking))
        t = queries[0, :, 0].long()
        dt = (k[:, None] - k[t][None]).float()  # T M
        tracks = queries[0, None, :, 1:].repeat(len(k), 1, 1)
        tracks[..., 0] += SPEED * dt
        point = ((queries[0, :, 2] - 10) / 5).round().long().tolist()
        visible = torch.ones(tracks.shape[:2], dtype=torch.bool)
        for j, p in enumerate(point):
            for i, kk in enumerate(k.tolist()):
                visible[i, j] = kk not in self.hidden.get(p, ())
        return tracks[None], visible[None]


def frames_numbered(T: int) -> np.ndarray:
    return np.broadcast_to(np.arange(T, dtype=np.uint8)[:, None, None, None], (T, 48, 64, 3)).copy()


def test_a_long_sequence_is_tracked_in_chained_chunks():
    T, ref = 150, 70
    queries = np.array([[5.0, 10 + 5 * p] for p in range(4)], np.float32)
    hidden = {1: set(range(92, 100)), 2: set(range(96, 100)), 3: set(range(40, 48)) | set(range(120, 130))}
    fake = FakePredictor(hidden)
    tracker = CoTrackerTracker(fake, CoTrackerConfig(chunk_frames=60, overlap=8, device="cpu"))
    out = tracker.track(frames_numbered(T), queries, ref)
    assert [(c[0], c[-1], both) for c, both in fake.calls] == [(40, 99, True), (92, 149, False), (47, 0, False)]
    assert out.uv.shape == (T, 4, 2) and out.uv.dtype == np.float32 and out.visible.shape == (T, 4)
    assert out.descriptors.shape == (4, 32) and out.descriptors.dtype == np.uint8
    truth = queries[None] + SPEED * (np.arange(T) - ref)[:, None, None] * np.array([1.0, 0.0])
    lost = np.zeros((T, 4), bool)
    lost[100:, 1] = True  # hidden in all the overlap's frames: lost from the end of the first chunk on
    lost[:40, 3] = True  # the same backwards
    hid = np.zeros((T, 4), bool)
    for p, ks in hidden.items():
        hid[sorted(ks), p] = True
    np.testing.assert_array_equal(out.visible, ~hid & ~lost)
    assert np.isnan(out.uv[lost]).all()
    np.testing.assert_allclose(out.uv[~lost], truth[~lost], atol=1e-4)


def test_a_short_sequence_is_one_chunk_and_one_way_from_frame_0():
    fake = FakePredictor({})
    tracker = CoTrackerTracker(fake, CoTrackerConfig(device="cpu"))
    out = tracker.track(frames_numbered(12), np.array([[3.0, 10.0]], np.float32), 0)
    assert [(c[0], c[-1], both) for c, both in fake.calls] == [(0, 11, False)]
    assert out.visible.all() and np.isfinite(out.uv).all()


@pytest.mark.parametrize(
    ("frames", "queries", "ref", "match"),
    [
        (np.zeros((4, 48, 64), np.uint8), np.zeros((1, 2)), 0, "frames must be"),
        (np.zeros((4, 48, 64, 3), np.uint8), np.zeros((0, 2)), 0, "no query points"),
        (np.zeros((4, 48, 64, 3), np.uint8), np.zeros((1, 2)), 4, "reference frame 4 outside"),
    ],
)
def test_bad_input_is_refused(frames, queries, ref, match):
    tracker = CoTrackerTracker(FakePredictor({}), CoTrackerConfig(device="cpu"))
    with pytest.raises(TrackerError, match=match):
        tracker.track(frames, queries, ref)


def test_chunks_must_overlap_less_than_half():
    with pytest.raises(ValueError, match="overlap"):
        CoTrackerConfig(chunk_frames=16, overlap=8)


def test_the_pipeline_needs_a_checkpoint_and_loads_it_once(tmp_path):
    with pytest.raises(TrackerError, match=r"--checkpoint PATH.*never downloaded"):
        make_tracker(TrackConfig(backend="cotracker3"), None, None, range(1))
    with pytest.raises(TrackerError, match=r"absent\.pth not found"):
        make_tracker(TrackConfig(backend="cotracker3", checkpoint=tmp_path / "absent.pth"), None, None, range(1))
    sd = {k: torch.from_numpy(v) for k, v in random_state_dict(official_shapes("online")).items()}
    sd["time_emb"] = torch.zeros(1, 16, 1110)
    torch.save(sd, tmp_path / "online.pth")
    config = TrackConfig(backend="cotracker3", checkpoint=tmp_path / "online.pth")
    first = make_tracker(config, None, None, range(1))
    assert isinstance(first, CoTrackerTracker) and first.predictor.model.window_len == 16
    assert make_tracker(config, None, None, range(1)).predictor is first.predictor


def test_without_torch_the_pipeline_says_how_to_install_it(tmp_path):
    code = (
        "import sys\n"
        "sys.modules['torch'] = None\n"  # what an environment without torch gives
        "from pathlib import Path\n"
        "from services.tracker.interface import TrackerError\n"
        "from services.tracker.pipeline import TrackConfig, make_tracker\n"
        "try:\n"
        "    make_tracker(TrackConfig(backend='cotracker3', checkpoint=Path('x.pth')), None, None, range(1))\n"
        "except TrackerError as exc:\n"
        "    print(exc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert "pip install '.[cotracker]'" in out.stdout


@pytest.fixture
def tiny_dataset(tmp_path):
    root = tmp_path / "ds"
    cam = Camera.create("cam0", 64, 48, [50, 0, 32, 0, 50, 24, 0, 0, 1], np.eye(4))
    (root / "cam0" / "rgb").mkdir(parents=True)
    (root / "cam0" / "depth").mkdir(parents=True)
    save_rig(root / "rig.yaml", [cam])
    for k in range(2):
        write_rgb(root / "cam0" / "rgb" / frame_name(k), np.zeros((48, 64, 3), np.uint8))
        write_depth(root / "cam0" / "depth" / frame_name(k), np.full((48, 64), 1000, np.uint16))
    return root


@pytest.mark.parametrize("command", ["track", "learn"])
def test_the_cli_asks_for_a_checkpoint(command, tiny_dataset, tmp_path, capsys):
    out = ["--out", str(tmp_path / ("t.npz" if command == "track" else "model"))]
    assert main([command, str(tiny_dataset), *out, "--tracker", "cotracker3"]) == 2
    assert "--checkpoint PATH" in capsys.readouterr().err
    missing = ["--checkpoint", str(tmp_path / "none.pth")]
    assert main([command, str(tiny_dataset), *out, "--tracker", "cotracker3", *missing]) == 2
    assert "none.pth not found" in capsys.readouterr().err


def test_the_tracker_service_reads_its_checkpoint_from_the_environment(monkeypatch):
    from services.tracker.settings import TrackerSettings

    monkeypatch.setenv("TRACKER_BACKEND", "cotracker3")
    monkeypatch.setenv("TRACKER_CHECKPOINT", "/data/checkpoints/cotracker3.pth")
    settings = TrackerSettings()
    assert settings.backend == "cotracker3" and str(settings.checkpoint) == "/data/checkpoints/cotracker3.pth"
    monkeypatch.setenv("TRACKER_CHECKPOINT", "")
    assert TrackerSettings().checkpoint is None

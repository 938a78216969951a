"""CoTracker3 against the official code's outputs (tests/fixtures/cotracker3, commit 82e02e8) from the same
deterministic random weights: the state_dict layout, the offline and online core models (with intermediates)
and the offline predictor with backward tracking; and checkpoint loading, strict, with errors that name why."""

import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")  # installed by `make setup` (the cotracker extra); skipped without it

from services.tracker.cotracker3 import (  # noqa: E402
    CheckpointError,
    OfflineModel,
    OnlineModel,
    Predictor,
    build_model,
    load_model,
)
from services.tracker.interface import TrackerError  # noqa: E402
from tests.unit.tracker.cotracker3_weights import GOLDEN, official_shapes, random_state_dict  # noqa: E402

TRACKS_ATOL = 1e-3  # px
PROB_ATOL = 1e-4
INTERMEDIATE_RTOL = 1e-4
WINDOW = {"offline": 60, "online": 16}


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN) as g:
        return dict(g)


@pytest.fixture(scope="module")
def weights():
    """kind -> the fixture's random state_dict, with the time embedding of that kind's window."""
    out = {}
    for kind, window in WINDOW.items():
        out[kind] = {k: torch.from_numpy(v) for k, v in random_state_dict(official_shapes(kind)).items()}
        out[kind]["time_emb"] = build_model(kind == "offline", window).state_dict()["time_emb"]
    return out


@pytest.fixture
def state_dict(weights):
    """A fresh copy (of the dict, not of its tensors) to change."""
    return lambda kind: dict(weights[kind])


@pytest.fixture(scope="module")
def models(weights):
    out = {}
    for kind in WINDOW:
        model = build_model(kind == "offline", WINDOW[kind])
        model.load_state_dict(weights[kind], strict=True)
        out[kind] = model.eval()
    return out


def close(actual, expected, rtol=INTERMEDIATE_RTOL):
    """Within ``rtol`` of the reference, relative to each element and (for elements near 0) to its largest."""
    expected = np.asarray(expected)
    np.testing.assert_allclose(actual, expected, rtol=rtol, atol=rtol * np.abs(expected).max())


@pytest.mark.parametrize("kind", WINDOW)
def test_state_dict_keys_and_shapes_are_the_official_ones(kind):
    model = build_model(kind == "offline", WINDOW[kind])
    assert {k: tuple(v.shape) for k, v in model.state_dict().items()} == official_shapes(kind)
    assert list(model.state_dict()) == list(official_shapes(kind))
    assert sum(p.numel() for p in model.parameters()) == 25_385_700


@pytest.mark.parametrize("kind", WINDOW)
def test_time_embedding(kind, golden):
    emb = build_model(kind == "offline", WINDOW[kind]).state_dict()["time_emb"]
    np.testing.assert_allclose(emb.numpy(), golden[f"time_emb_{kind}"], rtol=0, atol=1e-7)


def run_core(model, golden, video_key, iters=4):
    """The model's outputs and its first corr_mlp and updateformer outputs."""
    first: dict = {}

    def keep_first(name):
        def hook(module, args, output):
            if name not in first:
                first[name] = output.clone()

        return hook

    hooks = [getattr(model, name).register_forward_hook(keep_first(name)) for name in ("corr_mlp", "updateformer")]
    video = torch.from_numpy(golden[video_key]).float()
    try:
        with torch.no_grad():
            tracks, vis, conf = model(video, torch.from_numpy(golden["queries"]), iters=iters)
            fnet = model.fnet(2 * (video[0, [0, -1]] / 255.0) - 1)  # raw, before the L2 norm
    finally:
        for h in hooks:
            h.remove()
    return tracks, vis, conf, fnet, first


@pytest.mark.parametrize(("kind", "case"), [("offline", "offline_T10_it4"), ("online", "online_T20_it4")])
def test_core_model_matches_the_official_one(kind, case, models, golden):
    tracks, vis, conf, fnet, first = run_core(models[kind], golden, f"video_{kind}")
    close(fnet[0].numpy(), golden[f"{case}_fnet_frame0"])
    close(fnet[1].numpy(), golden[f"{case}_fnet_framelast"])  # online: the padded video's last frame, the same
    close(first["corr_mlp"].numpy(), golden[f"{case}_corr_mlp_call0"])
    close(first["updateformer"].numpy(), golden[f"{case}_updateformer_call0"])
    np.testing.assert_allclose(tracks.numpy(), golden[f"{case}_tracks"], rtol=0, atol=TRACKS_ATOL)
    np.testing.assert_allclose(vis.numpy(), golden[f"{case}_vis"], rtol=0, atol=PROB_ATOL)
    np.testing.assert_allclose(conf.numpy(), golden[f"{case}_conf"], rtol=0, atol=PROB_ATOL)


@pytest.mark.slow
def test_predictor_with_backward_tracking_matches_the_official_one(models, golden):
    video = torch.from_numpy(golden["video_predictor"]).float()
    tracks, visible = Predictor(models["offline"])(
        video, torch.from_numpy(golden["queries_predictor"]), backward_tracking=True
    )
    assert visible.dtype == torch.bool
    np.testing.assert_array_equal(visible.numpy(), golden["predictor_bwd_vis"])
    np.testing.assert_allclose(tracks.numpy(), golden["predictor_bwd_tracks"], rtol=0, atol=TRACKS_ATOL)


@pytest.mark.parametrize("kind", WINDOW)
@pytest.mark.parametrize("wrapped", [False, True])
def test_a_checkpoint_loads_strictly_its_window_read_from_time_emb(kind, wrapped, tmp_path, models, state_dict):
    sd = state_dict(kind)
    path = tmp_path / "ckpt.pth"
    torch.save({"model": sd} if wrapped else sd, path)
    model = load_model(path)
    assert isinstance(model, OfflineModel if kind == "offline" else OnlineModel)
    assert model.window_len == WINDOW[kind] and not model.training
    for k, v in models[kind].state_dict().items():
        assert torch.equal(model.state_dict()[k], v), k


def test_window_len_is_that_of_the_checkpoint(tmp_path, state_dict):
    sd = state_dict("offline")
    sd["time_emb"] = build_model(True, 24).state_dict()["time_emb"]
    torch.save(sd, tmp_path / "w24.pth")
    model = load_model(tmp_path / "w24.pth")
    assert model.window_len == 24 and isinstance(model, OfflineModel)
    assert isinstance(load_model(tmp_path / "w24.pth", offline=False), OnlineModel)


def test_a_missing_checkpoint_is_named(tmp_path):
    with pytest.raises(CheckpointError, match=r"nowhere\.pth not found.*never downloaded"):
        load_model(tmp_path / "nowhere.pth")
    assert issubclass(CheckpointError, TrackerError) and issubclass(CheckpointError, ValueError)


def test_a_file_that_is_no_checkpoint_is_named(tmp_path):
    (tmp_path / "junk.pth").write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match=r"junk\.pth is not a readable torch checkpoint"):
        load_model(tmp_path / "junk.pth")
    torch.save({"time_emb": [1, 2]}, tmp_path / "list.pth")
    with pytest.raises(CheckpointError, match="no state_dict of tensors"):
        load_model(tmp_path / "list.pth")


def test_wrong_keys_are_named(tmp_path, state_dict):
    sd = state_dict("offline")
    sd["corr_mlp.fc9.weight"] = sd.pop("corr_mlp.fc1.weight")
    torch.save(sd, tmp_path / "keys.pth")
    with pytest.raises(CheckpointError, match=r"1 missing keys \(corr_mlp\.fc1\.weight\).*1 unexpected keys"):
        load_model(tmp_path / "keys.pth")
    del sd["time_emb"]
    torch.save(sd, tmp_path / "no_time.pth")
    with pytest.raises(CheckpointError, match="no 'time_emb'"):
        load_model(tmp_path / "no_time.pth")


def test_wrong_shapes_are_named(tmp_path, state_dict):
    sd = state_dict("offline")
    sd["updateformer.flow_head.weight"] = torch.zeros(3, 384)
    torch.save(sd, tmp_path / "shape.pth")
    with pytest.raises(CheckpointError, match=r"updateformer\.flow_head\.weight is \(3, 384\), expected \(2, 384\)"):
        load_model(tmp_path / "shape.pth")


def test_nothing_else_imports_torch():
    code = (
        "import sys\n"
        "import services.tracker, services.tracker.pipeline, services.tracker.cli, services.tracker.service, "
        "services.cli, services.structure.cli\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_chunked_encoding_and_correlation_change_nothing(models, golden, monkeypatch):
    from services.tracker.cotracker3 import model as core

    monkeypatch.setattr(core, "FNET_CHUNK", 3)
    monkeypatch.setattr(core, "CORR_CHUNK", 10)  # 2 frames of the 5 points at a time
    tracks, vis, conf, _, first = run_core(models["offline"], golden, "video_offline")
    np.testing.assert_allclose(conf.numpy(), golden["offline_T10_it4_conf"], rtol=0, atol=PROB_ATOL)
    assert first["corr_mlp"].shape == (10, 256)
    np.testing.assert_allclose(tracks.numpy(), golden["offline_T10_it4_tracks"], rtol=0, atol=TRACKS_ATOL)
    np.testing.assert_allclose(vis.numpy(), golden["offline_T10_it4_vis"], rtol=0, atol=PROB_ATOL)


@pytest.mark.parametrize(("kind", "T"), [("offline", 1), ("online", 1), ("online", 10)])
def test_any_length_gives_tracks_of_every_frame(kind, T, models, golden):
    video = torch.from_numpy(golden["video_online"][:, :T, :, :32, :48]).float()
    queries = torch.tensor([[[0.0, 10.0, 12.0], [T - 1, 30.0, 20.0]]])
    with torch.no_grad():
        tracks, vis, conf = models[kind](video, queries)
    assert tracks.shape == (1, T, 2, 2) and vis.shape == conf.shape == (1, T, 2)
    assert torch.isfinite(tracks).all() and ((vis >= 0) & (vis <= 1)).all()

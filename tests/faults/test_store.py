"""The persisted model (issue 26, items 3 and 8): validated before it is written, crash-safe, previous versions
kept, a worse model kept but not made current unless asked, a corrupt folder survived."""

import json

import numpy as np
import pytest

from services.api.bus import load_persisted
from services.api.gateway import ModelHolder
from services.structure import store as store_module
from services.structure.model_codec import ModelError, worse_than
from services.structure.service import StructureService
from services.structure.settings import StructureSettings
from services.structure.store import ModelStore
from shared.bus import BusSettings, open_session
from shared.messages import TrackSet
from shared.service import Stop
from tests.conftest import free_port


def test_a_save_that_dies_before_the_switch_leaves_the_current_model(
    tmp_path, one_joint_model, two_joint_model, monkeypatch
):
    store = ModelStore(tmp_path)
    first = store.save(one_joint_model[1])
    real = store_module._write

    def crash(path, data):
        if path.name == "model.json":
            raise OSError("disk full")
        real(path, data)

    monkeypatch.setattr(store_module, "_write", crash)
    with pytest.raises(OSError):
        store.save(two_joint_model[1])
    assert store.load().version == first.version  # and every file it names is still there


def test_versions_are_kept_and_pruned(tmp_path, one_joint_model):
    KEEP = 3
    store = ModelStore(tmp_path, keep=KEEP)
    saved = []
    for i in range(KEEP + 2):
        doc = dict(one_joint_model[1].doc, version=f"v{i}")
        saved.append(
            store.save(
                type(one_joint_model[1])(
                    doc,
                    *[
                        getattr(one_joint_model[1], f)
                        for f in ("kinematics", "descriptors", "camera", "uv", "camera_ids")
                    ],
                )
            )
        )
    assert store.versions()[:KEEP] == [f"v{i}" for i in range(KEEP + 1, 1, -1)]
    assert len(store.versions()) == KEEP and store.load().version == f"v{KEEP + 1}"
    assert not list(tmp_path.glob("keypoints-v0.npz"))


def test_a_corrupt_current_model_falls_back_to_a_kept_version(tmp_path, one_joint_model, two_joint_model):
    store = ModelStore(tmp_path)
    store.save(one_joint_model[1])
    second = store.save(two_joint_model[1])
    (tmp_path / "model.json").write_text('{"format": "obik.model/1", "version": ')  # torn
    (tmp_path / second.doc["sidecar"]).write_bytes(b"not an npz")  # and its sidecar ruined
    with pytest.raises(ModelError):
        store.load()
    model, why = store.load_any()
    assert model.version == one_joint_model[1].version and why
    holder = ModelHolder()
    load_persisted(store, holder)  # what the api does at start
    assert holder.get().version == one_joint_model[1].version


def test_worse_than(one_joint_model, two_joint_model):
    assert "1 joints" in worse_than(one_joint_model[1], two_joint_model[1])
    assert worse_than(two_joint_model[1], one_joint_model[1]) is None


def _track_set(m, force=False):
    t = m.tracks
    empty_rgb, empty_depth = np.zeros((0, 1, 1, 3), np.uint8), np.zeros((0, 1, 1), np.uint16)
    return TrackSet(
        "r", 0, [], t.points, t.visible, t.camera.astype(np.int16), t.descriptors, t.uv, empty_rgb, empty_depth, force
    )


def test_a_worse_learned_model_is_kept_but_not_made_current_unless_asked(tmp_path, one_joint_model, two_joint_model):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(BusSettings(mode="router", connect=[], listen=[endpoint])) as session:
        stop = Stop()
        service = StructureService(session, StructureSettings(model_dir=tmp_path), stop)
        try:
            page = tmp_path / "report" / "index.html"
            good = service.learn(_track_set(two_joint_model[0]))
            assert good is not None and len(good.doc["joints"]) == 2
            assert good.version in page.read_text() and (tmp_path / "report" / "dendrogram.png").is_file()
            assert service.learn(_track_set(one_joint_model[0])) is None  # 2 bodies and 1 joint instead
            assert service.store.load().version == good.version and len(service.store.versions()) == 2
            assert good.version in page.read_text()  # the report stays the current model's
            forced = service.learn(_track_set(one_joint_model[0], force=True))
            assert forced is not None and service.store.load().version == forced.version
            assert forced.version in page.read_text()
        finally:
            stop.set()
            service.close()
    assert json.loads((tmp_path / "model.json").read_text())["version"] == forced.version

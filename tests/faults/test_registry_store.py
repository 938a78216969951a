"""The model store as the registry (issue 23, part 4): every version kept up to its bound (the current one
always), a rollback that loses nothing and survives a restart, and a crash between any two writes that leaves a
readable current model."""

import dataclasses
import json
import os

import numpy as np
import pytest

from services.api.bus import load_persisted
from services.api.gateway import ModelHolder
from services.structure import store as store_module
from services.structure.model_codec import ModelError
from services.structure.store import ModelStore, UnknownVersion
from shared.messages import InvalidName


def versions(model, n):
    """``n`` versions of ``model``, oldest first: v0, v1, ..."""
    return [dataclasses.replace(model, doc={**model.doc, "version": f"v{i}"}) for i in range(n)]


def die_renaming(monkeypatch, name):
    """The process dies (nothing of the store runs after) when it renames a temporary file to ``name``."""
    real = os.replace

    def dies(src, dst):
        if os.path.basename(dst) == name:
            raise SystemExit("killed")
        real(src, dst)

    monkeypatch.setattr(store_module.os, "replace", dies)


def _files(root, version):
    return sorted(p.name for p in root.iterdir() if version in p.name)


def test_the_newest_versions_are_kept_up_to_the_bound(tmp_path, two_joint_model):
    store = ModelStore(tmp_path, keep=3)
    for m in versions(two_joint_model[1], 6):
        store.save(m, figures={"q": np.arange(3.0)})
    assert store.versions() == ["v5", "v4", "v3"] and store.load().version == "v5"
    listed = store.catalogue()
    assert [(v.version, v.current, v.bodies, v.joints) for v in listed] == [
        ("v5", True, 3, 2),
        ("v4", False, 3, 2),
        ("v3", False, 3, 2),
    ]
    assert _files(tmp_path, "v2") == [] and _files(tmp_path, "v0") == []  # every file of a pruned version
    assert _files(tmp_path, "v3") == ["figures-v3.npz", "keypoints-v3.npz", "model-v3.json"]
    with pytest.raises(ValueError, match="at least one"):
        ModelStore(tmp_path, keep=0)


def test_the_current_version_is_kept_beyond_the_bound(tmp_path, two_joint_model):
    store = ModelStore(tmp_path, keep=2)
    v0, v1, v2, v3 = versions(two_joint_model[1], 4)
    store.save(v0)
    store.save(v1)
    store.promote("v0")
    store.save(v2, current=False)  # a worse model: kept, not made current
    store.save(v3, current=False)
    assert store.versions() == ["v3", "v2", "v0"] and store.load().version == "v0"


def test_a_rollback_loses_no_version_and_a_restart_serves_it(tmp_path, two_joint_model):
    store = ModelStore(tmp_path, keep=5)
    for m in versions(two_joint_model[1], 4):
        store.save(m)
    before = store.versions()
    rolled = store.promote("v1")
    assert rolled.version == "v1" and store.load().version == "v1"
    assert store.versions() == before  # nothing removed, the order is still the order of learning
    assert [v.version for v in store.catalogue() if v.current] == ["v1"]
    assert store.doc("v1") == json.loads((tmp_path / "model.json").read_text())
    restarted = ModelStore(tmp_path, keep=5)  # a restart: a new store on the same folder
    assert restarted.load().version == "v1"
    holder = ModelHolder()
    load_persisted(restarted, holder)  # what the api does at start
    assert holder.get().version == "v1"
    # a model learned afterwards becomes the newest and the current one; the rolled-back one stays
    store.save(dataclasses.replace(two_joint_model[1], doc={**two_joint_model[1].doc, "version": "v4"}))
    assert store.versions() == ["v4", *before] and store.load().version == "v4"


@pytest.mark.parametrize(
    ("version", "error", "message"),
    [
        ("v9", UnknownVersion, "no model version 'v9' is kept (2 are, the newest v1)"),
        ("../v0", InvalidName, "invalid model version"),
        ("x" * 65, InvalidName, "invalid model version"),
    ],
)
def test_a_rollback_to_a_version_not_kept_changes_nothing(tmp_path, two_joint_model, version, error, message):
    store = ModelStore(tmp_path)
    for m in versions(two_joint_model[1], 2):
        store.save(m)
    with pytest.raises(error, match=message.replace("(", r"\(").replace(")", r"\)")):
        store.promote(version)
    with pytest.raises(error):
        store.doc(version)
    assert store.load().version == "v1"


def test_a_rollback_to_a_damaged_version_changes_nothing(tmp_path, two_joint_model):
    store = ModelStore(tmp_path)
    v0, _ = (store.save(m) for m in versions(two_joint_model[1], 2))
    (tmp_path / v0.doc["sidecar"]).write_bytes(b"not an npz")
    with pytest.raises(ModelError) as err:
        store.promote("v0")
    assert not isinstance(err.value, UnknownVersion)
    assert store.load().version == "v1"


@pytest.mark.parametrize("named", [7, "bad name!", "v1"])
def test_a_kept_file_that_names_another_version_is_left_out_of_the_listing(tmp_path, two_joint_model, named):
    store = ModelStore(tmp_path)
    for m in versions(two_joint_model[1], 3):
        store.save(m)
    path = tmp_path / "model-v0.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), "version": named}))
    assert [e.version for e in store.catalogue()] == ["v2", "v1"]
    assert [e.current for e in store.catalogue()] == [True, False]


@pytest.mark.parametrize("crash_at", ["keypoints-v1.npz", "figures-v1.npz", "model-v1.json", "model.json"])
def test_a_save_that_dies_between_writes_leaves_a_readable_current_model(
    tmp_path, two_joint_model, monkeypatch, crash_at
):
    """The process dies after writing a file's temporary copy and before renaming it: the current model is the
    previous one, complete, for this process and for the next; a version whose model-<version>.json was not
    renamed into place is not listed."""
    store = ModelStore(tmp_path)
    v0, v1 = versions(two_joint_model[1], 2)
    store.save(v0, figures={"q": np.arange(3.0)})
    die_renaming(monkeypatch, crash_at)
    with pytest.raises(SystemExit):
        store.save(v1, figures={"q": np.arange(3.0)})
    monkeypatch.undo()
    for reader in (store, ModelStore(tmp_path)):
        assert reader.load().version == "v0"
        assert reader.load_any()[1] is None  # the current model itself reads, no fallback needed
    listed = ModelStore(tmp_path).versions()
    assert listed == (["v1", "v0"] if crash_at == "model.json" else ["v0"])
    ModelStore(tmp_path).save(v1)  # the next save completes over the leftovers
    assert ModelStore(tmp_path).load().version == "v1"


def test_a_rollback_that_dies_before_the_switch_leaves_the_current_model(tmp_path, two_joint_model, monkeypatch):
    store = ModelStore(tmp_path)
    for m in versions(two_joint_model[1], 2):
        store.save(m)
    die_renaming(monkeypatch, "model.json")
    with pytest.raises(SystemExit):
        store.promote("v0")
    monkeypatch.undo()
    assert ModelStore(tmp_path).load().version == "v1" and ModelStore(tmp_path).versions() == ["v1", "v0"]
    assert [v.version for v in ModelStore(tmp_path).catalogue()] == ["v1", "v0"]  # the leftover is no version

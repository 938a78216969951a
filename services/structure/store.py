"""The model directory (contracts), read and written here and nowhere else.

``MODEL_DIR/model.json`` is the current model: format ``obik.model/1``; ``sidecar`` names ``keypoints-<version>.npz``
with the keypoints' reference coordinates ``X`` (N, 3) world metres, body ``body`` (N,) (-1 unassigned), ORB
``descriptors`` (N, 32) uint8, ``camera`` (N,) index into ``camera_ids``, reference pixel ``uv`` (N, 2);
``reference`` names a folder ``reference-<version>`` with each camera's reference frame (``<camera_id>_rgb.png``
8-bit RGB, ``<camera_id>_depth.png`` 16-bit millimetres); ``figures`` names ``figures-<version>.npz``, the data
behind the paper's figures. Every version also keeps its own ``model-<version>.json``.

Writing is crash-safe: a version's files are written under temporary names, fsynced and renamed, and only then is
``model.json`` replaced (also fsynced), so a reader sees the old model or the new one, never a mix, and the
previous versions stay until the new one is complete. The newest :data:`KEEP` versions are kept, the current one
always. A model is validated completely (:func:`decode_model`) before anything of it is written.
"""

from __future__ import annotations

import io
import json
import os
import shutil
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from services.structure.model_codec import Model, ModelError, decode_model, encode_sidecar
from shared.messages import InvalidName, check_name, under

KEEP = 3  # versions kept on disk, the current one besides


def _write(path: Path, data: bytes) -> None:
    """``data`` at ``path``, fsynced, through a temporary file renamed into place."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class ModelStore:
    """The model directory ``root``: save versions, load the current one or any kept version, make one current."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def save(self, model: Model, figures: Mapping[str, np.ndarray] | None = None, current: bool = True) -> Model:
        """Write ``model`` as a version (validated first), make it current unless ``current`` is False, prune old
        versions; returns the model as written (its ``model.json`` naming its files)."""
        v = check_name("model version", model.version)
        self.root.mkdir(parents=True, exist_ok=True)
        doc = dict(model.doc)
        doc["sidecar"] = f"keypoints-{v}.npz"
        sidecar = encode_sidecar(model)
        decode_model(doc, sidecar, model.reference)
        _write(self.root / doc["sidecar"], sidecar)
        doc.pop("reference", None)
        if model.reference:
            doc["reference"] = self._write_reference(v, model.reference)
        doc.pop("figures", None)
        if figures:
            buf = io.BytesIO()
            np.savez_compressed(buf, **figures)  # type: ignore[arg-type]
            doc["figures"] = f"figures-{v}.npz"
            _write(self.root / doc["figures"], buf.getvalue())
        text = json.dumps(doc, indent=2).encode()
        _write(self.root / f"model-{v}.json", text)
        _fsync_dir(self.root)
        if current:
            _write(self.root / "model.json", text)
            _fsync_dir(self.root)
        self._prune()
        return replace(model, doc=doc)

    def _write_reference(self, version: str, reference: Mapping[str, bytes]) -> str:
        name = f"reference-{version}"
        tmp = self.root / f".{name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        for stem, png in reference.items():
            _write(under(tmp, f"{check_name('reference image', stem)}.png"), png)
        _fsync_dir(tmp)
        shutil.rmtree(self.root / name, ignore_errors=True)
        os.replace(tmp, self.root / name)
        return name

    def load(self, version: str | None = None) -> Model:
        """The current model (``version`` None) or a kept version; raises :class:`ModelError` naming the problem."""
        name = "model.json" if version is None else f"model-{check_name('model version', version)}.json"
        try:
            doc = json.loads((self.root / name).read_text())
            sidecar = under(self.root, doc["sidecar"]).read_bytes()
            reference = {}
            if doc.get("reference"):
                for png in sorted(under(self.root, doc["reference"]).glob("*.png")):
                    reference[png.stem] = png.read_bytes()
        except FileNotFoundError as exc:
            raise ModelError(f"no model in {self.root}: {exc.filename} is missing") from exc
        except (OSError, json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, InvalidName) as exc:
            raise ModelError(f"invalid {name} in {self.root}: {type(exc).__name__}: {exc}") from exc
        return decode_model(doc, sidecar, reference)

    def figures(self, model: Model) -> dict[str, np.ndarray]:
        """The arrays behind the paper's figures of ``model`` (``figures-<version>.npz``), empty where none are kept
        or they cannot be read."""
        name = model.doc.get("figures")
        if not isinstance(name, str):
            return {}
        try:
            with np.load(under(self.root, name)) as npz:
                return {k: npz[k] for k in npz.files}
        except (OSError, ValueError, TypeError, InvalidName):
            return {}

    def write_report(self, files: Mapping[str, bytes]) -> Path:
        """``report/`` (:mod:`services.structure.report`): ``files`` written, files of an older report removed."""
        out = self.root / "report"
        out.mkdir(parents=True, exist_ok=True)
        for old in out.iterdir():
            if old.is_file() and old.name not in files:
                old.unlink()
        for name, data in files.items():
            _write(out / check_name("report file", name), data)
        return out / "index.html"

    def load_any(self) -> tuple[Model, str | None]:
        """The current model, or where it cannot be read, the newest kept version that can (with the reason the
        current one could not); raises :class:`ModelError` when none can."""
        try:
            return self.load(), None
        except ModelError as exc:
            for v in self.versions():
                try:
                    return self.load(v), str(exc)
                except ModelError:
                    continue
            raise

    def versions(self) -> list[str]:
        """The versions kept, newest first."""
        found = sorted(self.root.glob("model-*.json"), key=lambda p: p.stat().st_mtime, reverse=True)
        return [p.name.removeprefix("model-").removesuffix(".json") for p in found]

    def promote(self, version: str) -> Model:
        """Make kept ``version`` the current model."""
        model = self.load(version)
        _write(self.root / "model.json", (self.root / f"model-{version}.json").read_bytes())
        _fsync_dir(self.root)
        return model

    def _prune(self) -> None:
        try:
            current = json.loads((self.root / "model.json").read_text()).get("version")
        except (OSError, ValueError):
            current = None
        keep = set(self.versions()[:KEEP]) | {current}
        for path in self.root.iterdir():
            prefix, _, rest = path.name.partition("-")
            if prefix not in ("model", "keypoints", "reference", "figures") or not rest:
                continue
            version = rest.removesuffix(".json").removesuffix(".npz")
            if version not in keep:
                shutil.rmtree(path) if path.is_dir() else path.unlink()

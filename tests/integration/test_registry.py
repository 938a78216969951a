"""The model registry in a real stack (issue 23, part 4): the api (its own process, real uvicorn) and the structure
service on a Zenoh router on 127.0.0.1. A rollback over HTTP and one over the bus are served by the gateway; after
restarting either process the same version is current and every version is still listed."""

import httpx
import pytest

from services.structure.learn import learn
from services.structure.model import build_model
from services.structure.service import StructureService
from services.structure.settings import StructureSettings
from services.structure.store import ModelStore
from shared import codec, topics
from shared.bus import BusSettings, open_session
from shared.messages import MakeCurrent, ModelVersion, RegistryRefusal
from shared.service import Stop
from tests.conftest import free_port, wait_for
from tests.faults.test_registry_store import versions
from tests.integration.api_process import ApiProcess
from tests.unit.structure.synthetic import Joint, chain

pytestmark = pytest.mark.integration


class Api(ApiProcess):
    def version(self) -> str | None:
        return httpx.get(self.url + "/v1/model", timeout=5).json().get("version")


def _make_current(session, version: str):
    (reply,) = session.get(topics.MODEL_CURRENT, payload=codec.encode(MakeCurrent(version=version)), timeout=10)
    if reply.ok is not None:
        return codec.decode(reply.ok.payload.to_bytes(), ModelVersion)
    return codec.decode(reply.err.payload.to_bytes(), RegistryRefusal)


def test_rollbacks_over_http_and_the_bus_survive_restarts(tmp_path):
    m = chain([Joint("revolute", (0, 0, 1), (0, 0, 0.15))])
    store = ModelStore(tmp_path / "structure")
    for model in versions(build_model(learn(m.tracks), m.tracks, []), 3):
        store.save(model)  # v0, v1, v2; v2 current
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = StructureSettings(model_dir=tmp_path / "structure", max_versions=5)
    with open_session(BusSettings(mode="router", connect=[], listen=[endpoint])) as router:
        stop = Stop()
        structure = StructureService(router, settings, stop)
        api = Api(endpoint, tmp_path / "api", free_port())
        try:
            assert wait_for(lambda: api.version() == "v2", 20)
            listed = httpx.get(api.url + "/v1/models").json()
            assert listed["current"] == "v2" and [v["version"] for v in listed["versions"]] == ["v2", "v1", "v0"]
            assert listed["keep"] == 5 and httpx.get(api.url + "/v1/models/v0").json()["version"] == "v0"

            r = httpx.post(api.url + "/v1/models/v0/current", timeout=10)  # over HTTP, through the bus
            assert r.status_code == 200 and r.json() == {"version": "v0", "serving": True}, r.text
            assert api.version() == "v0" and ModelStore(tmp_path / "structure").load().version == "v0"
            r = httpx.post(api.url + "/v1/models/v9/current", timeout=10)
            assert r.status_code == 404 and "no model version 'v9'" in r.json()["detail"], r.text

            with open_session(BusSettings(connect=[endpoint])) as operator:  # over the bus
                assert _make_current(operator, "v1") == ModelVersion("v1", store.doc("v1")["created"], True, 2, 1)
                refusal = _make_current(operator, "v9")
                assert refusal.unknown and "no model version 'v9'" in refusal.message
            assert wait_for(lambda: api.version() == "v1", 10)
            page = tmp_path / "structure" / "report" / "index.html"
            assert wait_for(lambda: page.is_file() and "<h1>obik model v1</h1>" in page.read_text(), 60)

            api.stop()  # the gateway restarted serves the same version
            api = Api(endpoint, tmp_path / "api", free_port())
            assert api.version() == "v1"

            stop.set()  # and so does the structure service, restarted
            structure.close()
            r = httpx.get(api.url + "/v1/models", timeout=10)
            assert r.status_code == 503 and "no structure service answered" in r.json()["detail"]
            stop = Stop()
            structure = StructureService(router, settings, stop)
            listed = httpx.get(api.url + "/v1/models", timeout=10).json()
            assert listed["current"] == "v1" and [v["version"] for v in listed["versions"]] == ["v2", "v1", "v0"]
            assert api.version() == "v1"
            # back to a version the gateway kept a copy of: switched to in its own store, not written again
            r = httpx.post(api.url + "/v1/models/v2/current", timeout=10)
            assert r.status_code == 200 and r.json() == {"version": "v2", "serving": True}, r.text
            assert ModelStore(tmp_path / "api").versions() == ["v1", "v0", "v2"]  # in the order it got them
            assert ModelStore(tmp_path / "api").load().version == "v2"
        finally:
            api.stop()
            stop.set()
            structure.close()

"""Schemathesis against the gateway's ``/openapi.json``: a bounded number of generated requests per operation,
valid and invalid, never gets a 5xx (the gateway answers bad input with a 4xx that names the problem)."""

import itertools

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis.checks import not_a_server_error

from services.api.app import create_app
from services.api.gateway import ModelHolder
from services.api.registry import LocalRegistry
from services.api.settings import ApiSettings
from services.structure.learn import learn
from services.structure.model import build_model
from services.structure.store import ModelStore
from tests.unit.structure.synthetic import Joint, chain


class AcceptingRuns:
    """A bus that accepts every learning run and publishes nowhere."""

    def publish(self, state):
        pass

    def learning(self):
        return None

    def last_failure(self):
        return None

    def rejected(self):
        return {}

    def start_run(self, request):
        return None


@pytest.fixture(scope="module")
def gateway_schema(tmp_path_factory):
    m = chain([Joint("revolute", (0, 0, 1), (0, 0, 0.15)), Joint("revolute", (0, 1, 0), (0, 0, 0.45))])
    store = ModelStore(tmp_path_factory.mktemp("model"))
    holder = ModelHolder(store.save(build_model(learn(m.tracks), m.tracks, [])))
    app = create_app(ApiSettings(), holder, AcceptingRuns(), LocalRegistry(store, holder))
    return schemathesis.openapi.from_asgi("/openapi.json", app)


def test_no_request_gets_a_server_error(gateway_schema):
    operations = [result.ok() for result in gateway_schema.get_all_operations()]
    assert {op.path for op in operations} >= {
        "/v1/model",
        "/v1/learn",
        "/v1/estimate/keypoints",
        "/v1/models",
        "/v1/models/{version}",
        "/v1/models/{version}/current",
    }
    for op, mode in itertools.product(operations, schemathesis.GenerationMode):

        @given(case=op.as_strategy(mode))
        @settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def no_server_error(case):
            case.call_and_validate(checks=[not_a_server_error])

        try:
            no_server_error()
        except Unsatisfiable:  # an operation without parameters or body has no invalid requests to make
            assert mode is schemathesis.GenerationMode.NEGATIVE

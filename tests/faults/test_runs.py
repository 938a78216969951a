"""Runs that never end, and statuses from the wrong service (issue 26, item 4): the gateway's book of runs."""

import time

import pytest

from services.api.bus import GatewayBus
from services.api.gateway import ModelHolder
from services.structure.store import ModelStore
from shared import codec, topics
from shared.bus import BusSettings, declare_presence, open_session
from shared.messages import RunStatus
from shared.runs import RunBook
from shared.service import Stop
from tests.conftest import free_port, wait_for

TIMEOUTS = {"api": 30.0, "sim": 60.0, "tracker": 100.0, "structure": 100.0}


def book(*alive: str) -> RunBook:
    b = RunBook(TIMEOUTS)
    for name in alive or ("sim", "tracker", "structure"):
        b.service_up(name)
    return b


def s(service: str, state: str = "running", run_id: str = "r") -> RunStatus:
    return RunStatus(run_id, service, state, service)


def test_a_run_whose_stage_says_nothing_times_out():
    b = book()
    b.requested("r", 0.0)
    b.take(s("sim"), 1.0)
    b.take(s("tracker"), 2.0)
    assert b.expire(50.0) == [] and b.learning() is not None
    assert b.expire(102.5) == ["r"] and b.learning() is None
    failure = b.last_failure()
    assert failure.run_id == "r" and "tracker" in failure.message and "100 s" in failure.message


def test_a_request_the_simulator_never_starts_times_out():
    b = book()
    b.requested("r", 0.0)
    assert b.expire(29.0) == [] and b.expire(31.0) == ["r"] and b.learning() is None
    assert "sim" in b.last_failure().message


def test_a_stage_that_leaves_the_bus_fails_its_run():
    b = book()
    b.requested("r", 0.0)
    b.take(s("sim", "done"), 1.0)  # the tracker's turn: it was killed mid-run
    assert b.service_gone("tracker", 2.0) == ["r"]
    assert b.learning() is None and "tracker service left the bus" in b.last_failure().message


def test_a_failure_before_the_simulators_reply_is_not_overwritten():
    b = book()
    b.take(s("sim", "failed"), 0.0)  # the sim failed the run before request_run returned
    b.requested("r", 0.1)
    assert b.learning() is None and b.last_failure().service == "sim"


def test_statuses_only_from_stages_that_are_on_the_bus():
    b = book("sim")
    b.requested("r", 0.0)
    assert "not a stage" in b.take(s("evil"), 1.0)
    assert "not on the bus" in b.take(s("structure", "done"), 1.0)  # no structure service: no such word
    assert b.learning() is not None


def test_a_finished_run_cannot_be_revived():
    b = book()
    b.take(s("structure", "done"), 0.0)
    assert "over" in b.take(s("structure", "running"), 1.0)
    assert b.learning() is None


@pytest.mark.integration
def test_the_gateway_takes_statuses_only_on_their_services_key(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(BusSettings(mode="router", connect=[], listen=[endpoint])) as session:
        runs, stop = RunBook(TIMEOUTS), Stop()
        bus = GatewayBus(session, ModelHolder(), ModelStore(tmp_path), stop, runs)
        try:
            with open_session(BusSettings(connect=[endpoint])) as c:
                token = declare_presence(c, "structure")
                time.sleep(0.5)
                c.put(topics.run_status("evil"), codec.encode(s("structure", run_id="fake")))
                assert wait_for(lambda: sum(bus.rejected().values()) == 1, 10)
                assert bus.learning() is None
                c.put(topics.run_status("structure"), codec.encode(s("structure", run_id="real")))
                assert wait_for(lambda: bus.learning() is not None, 10)
                token.undeclare()  # the structure service leaves mid-run
                assert wait_for(lambda: bus.learning() is None, 10)
                assert "left the bus" in bus.last_failure().message
        finally:
            bus.close()

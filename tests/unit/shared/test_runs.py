"""Learning runs on the bus: the simulator's answer to a request, and following a run's statuses to its end,
over a loopback router."""

import pytest

from shared import codec, topics
from shared.bus import BusSettings, open_session
from shared.messages import LearnRequest, RunStatus
from shared.runs import RunFollower, StatusReporter, request_run, run_finished
from tests.conftest import free_port


def test_a_run_is_over_when_failed_or_learned():
    s = lambda service, state: RunStatus(run_id="r", service=service, state=state, stage="x")  # noqa: E731
    assert run_finished(s("tracker", "failed")) and run_finished(s("structure", "done"))
    assert not run_finished(s("sim", "done")) and not run_finished(s("structure", "running"))


def test_requests_are_answered_and_runs_followed_to_their_end():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(BusSettings(mode="router", connect=[], listen=[endpoint])) as bus:
        assert request_run(bus, LearnRequest(run_id="r"), timeout_s=0.5) == "no simulator on the bus"

        def control(query):
            request = codec.decode(query.payload.to_bytes(), LearnRequest)
            if request.trajectory == "knee":
                query.reply_err(b"unknown joint knee")
            else:
                query.reply(topics.SIM_CONTROL, b"ok")

        queryable = bus.declare_queryable(topics.SIM_CONTROL, control)
        assert request_run(bus, LearnRequest(run_id="r", trajectory="knee")) == "unknown joint knee"
        sim, structure = StatusReporter(bus, "sim"), StatusReporter(bus, "structure")
        with RunFollower(bus) as follower:
            assert request_run(bus, LearnRequest(run_id="r")) is None
            sim("other", "running", "rendering")  # another run's status is not this run's
            sim("r", "done", "published")
            structure("r", "done", "learned")
            sim("r", "running", "after the end")  # not read: the run was over
            seen = [(e.service, e.state) for e in follower.events("r", 10)]
            assert seen == [("sim", "done"), ("structure", "done")]
            with pytest.raises(TimeoutError, match="not over"):
                list(follower.events("never", 1.5))
        queryable.undeclare()

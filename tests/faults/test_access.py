"""The secured bus (issue 26, "the bus itself"): a router configured by ``shared.access.setup`` refuses clients
without valid credentials, and users that do not own a key cannot publish on it, hold its queryable or its
presence token, or start runs; the owners' traffic, the model's advanced publisher included, flows."""

import queue
import time

import pytest
import zenoh

from shared import codec, topics
from shared.access import OPERATOR, password_file, setup
from shared.bus import BusSettings, alive_services, declare_presence, open_session
from shared.messages import LearnRequest, ModelMessage
from shared.model_channel import ModelPublisher, fetch_latest
from shared.runs import request_run
from tests.conftest import free_port, wait_for

pytestmark = pytest.mark.integration


@pytest.fixture
def secured(tmp_path):
    config = setup(tmp_path / "bus")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(BusSettings(mode="router", connect=[], listen=[endpoint], config=config)):
        yield endpoint, tmp_path / "bus"


def as_user(endpoint, bus_dir, user, password_path=None) -> zenoh.Session:
    pw = password_path or password_file(bus_dir, user)
    return open_session(BusSettings(connect=[endpoint], connect_timeout_ms=2000, user=user, password_file=pw))


def test_setup_keeps_its_passwords(tmp_path):
    setup(tmp_path)
    before = password_file(tmp_path, "api").read_text()
    setup(tmp_path)
    assert (
        password_file(tmp_path, "api").read_text() == before
        and oct(password_file(tmp_path, "api").stat().st_mode)[-3:] == "600"
    )


def test_clients_without_valid_credentials_cannot_join(secured, tmp_path):
    endpoint, bus_dir = secured
    with pytest.raises(Exception, match="connect"):
        open_session(BusSettings(connect=[endpoint], connect_timeout_ms=2000))
    wrong = tmp_path / "wrong"
    wrong.write_text("not-the-password")
    with pytest.raises(Exception, match="connect"):
        as_user(endpoint, bus_dir, "api", wrong)


def test_only_the_structure_service_publishes_models(secured):
    endpoint, bus_dir = secured
    got: queue.Queue = queue.Queue()
    with as_user(endpoint, bus_dir, "api") as api, as_user(endpoint, bus_dir, "structure") as structure:
        sub = zenoh.ext.declare_advanced_subscriber(
            api,
            topics.MODEL,
            lambda s: got.put(s.payload.to_bytes()),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
        )
        time.sleep(0.5)
        for user in ("api", "tracker", "sim", OPERATOR):
            with as_user(endpoint, bus_dir, user) as other:
                other.put(topics.MODEL, b"forged by " + user.encode())
                ModelPublisher(other).publish(ModelMessage({"forged": user}))
        time.sleep(1.0)
        assert got.empty(), got.get()
        publisher = ModelPublisher(structure)
        publisher.publish(ModelMessage({"version": "v1"}))
        assert codec.decode(got.get(timeout=5), ModelMessage).model == {"version": "v1"}
        with as_user(endpoint, bus_dir, OPERATOR) as reader:
            assert fetch_latest(reader, 5).model == {"version": "v1"}  # the queryable answers everyone
        publisher.close()
        sub.undeclare()


def test_only_the_api_and_the_operator_start_runs_and_only_the_sim_answers(secured):
    endpoint, bus_dir = secured
    with as_user(endpoint, bus_dir, "sim") as sim, as_user(endpoint, bus_dir, "tracker") as tracker:
        q = sim.declare_queryable(topics.SIM_CONTROL, lambda query: query.reply(topics.SIM_CONTROL, b"{}"))
        fake = tracker.declare_queryable(topics.SIM_CONTROL, lambda query: query.reply(topics.SIM_CONTROL, b"fake"))
        time.sleep(0.5)
        for user in ("api", OPERATOR):
            with as_user(endpoint, bus_dir, user) as asker:
                replies = [r.ok.payload.to_bytes() for r in asker.get(topics.SIM_CONTROL, timeout=3) if r.ok]
                assert replies == [b"{}"], (user, replies)
        for user in ("tracker", "structure"):
            with as_user(endpoint, bus_dir, user) as asker:
                assert request_run(asker, LearnRequest("r"), timeout_s=2) == "no simulator on the bus"
        q.undeclare()
        fake.undeclare()


def test_only_the_api_and_the_operator_roll_the_model_back(secured):
    endpoint, bus_dir = secured
    with as_user(endpoint, bus_dir, "structure") as structure:
        q = structure.declare_queryable(topics.MODEL_CURRENT, lambda query: query.reply(topics.MODEL_CURRENT, b"{}"))
        time.sleep(0.5)
        for user, answered in (("api", True), (OPERATOR, True), ("tracker", False), ("sim", False)):
            with as_user(endpoint, bus_dir, user) as asker:
                replies = [r.ok.payload.to_bytes() for r in asker.get(topics.MODEL_CURRENT, timeout=2) if r.ok]
                assert replies == ([b"{}"] if answered else []), (user, replies)
        q.undeclare()


def test_a_service_presence_cannot_be_faked(secured):
    endpoint, bus_dir = secured
    with as_user(endpoint, bus_dir, "tracker") as tracker, as_user(endpoint, bus_dir, OPERATOR) as op:
        fake = declare_presence(tracker, "structure")
        real = declare_presence(tracker, "tracker")
        assert wait_for(lambda: "tracker" in alive_services(op, 0.5), 5)
        assert "structure" not in alive_services(op, 1.0)
        fake.undeclare()
        real.undeclare()


def test_a_mechanisms_services_are_pinged_on_its_keys(secured):
    """``obik ping --mechanism M`` (a mechanism's services' compose healthcheck): present on ``obik/M/service/...``,
    as each service's own user only; the default mechanism's ping does not see them, nor M's the default one's."""
    import json
    import os
    import subprocess
    import sys

    endpoint, bus_dir = secured
    env = {
        **os.environ,
        "OBIK_ZENOH_CONNECT": json.dumps([endpoint]),
        "OBIK_ZENOH_USER": OPERATOR,
        "OBIK_ZENOH_PASSWORD_FILE": str(password_file(bus_dir, OPERATOR)),
    }

    def ping(*args: str) -> subprocess.CompletedProcess:
        cmd = [sys.executable, "-m", "services.cli", "ping", *args, "--timeout", "2"]
        return subprocess.run(cmd, env=env, capture_output=True, text=True)

    keys = topics.mechanism_keys("crane")
    with as_user(endpoint, bus_dir, "tracker") as tracker, as_user(endpoint, bus_dir, "sim") as sim:
        tokens = [declare_presence(tracker, "tracker", keys), declare_presence(sim, "structure", keys)]
        default = declare_presence(sim, "sim")
        assert ping("--mechanism", "crane", "tracker").returncode == 0
        faked = ping("--mechanism", "crane", "structure")
        assert faked.returncode == 1 and "absent: structure" in faked.stdout
        assert ping("tracker").returncode == 1 and ping("--mechanism", "crane", "sim").returncode == 1
        assert ping("sim").returncode == 0
        bad = ping("--mechanism", "../x", "sim")
        assert bad.returncode == 2 and "mechanism" in bad.stderr, bad
        for token in (*tokens, default):
            token.undeclare()


@pytest.mark.slow
def test_the_local_stack_runs_on_a_secured_bus(tmp_path):
    from services import stack

    cfg = stack.StackConfig(run_dir=tmp_path / "run", port=free_port(), secure=True)
    env = {
        "API_PORT": str(free_port()),
        "API_MODEL_DIR": str(tmp_path / "api"),
        "STRUCTURE_MODEL_DIR": str(tmp_path / "model"),
        "TRACKER_WORK_DIR": str(tmp_path / "runs"),
    }
    stack.up(cfg, env)
    try:
        assert all(alive for _, _, alive in stack.status(cfg))
        with pytest.raises(Exception, match="connect"):
            open_session(BusSettings(connect=[cfg.endpoint], connect_timeout_ms=2000))
    finally:
        stack.down(cfg)


def test_the_router_process_serves_its_users_with_a_healthcheck_user_in_its_environment(tmp_path):
    """As compose runs it: OBIK_ZENOH_USER and OBIK_ZENOH_PASSWORD_FILE are set in the router's container for its
    healthcheck (``obik ping router``) and must not replace the router's own authentication (its user dictionary)."""
    import json
    import os
    import subprocess
    import sys

    config = setup(tmp_path / "bus")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {
        **os.environ,
        "OBIK_ZENOH_LISTEN": json.dumps([endpoint]),
        "OBIK_ZENOH_CONNECT": json.dumps([endpoint]),
        "OBIK_ZENOH_CONFIG": str(config),
        "OBIK_ZENOH_USER": OPERATOR,
        "OBIK_ZENOH_PASSWORD_FILE": str(password_file(tmp_path / "bus", OPERATOR)),
    }
    router = subprocess.Popen(
        [sys.executable, "-m", "shared.router"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        ping = [sys.executable, "-m", "services.cli", "ping", "router", "--timeout", "5"]
        assert wait_for(lambda: subprocess.run(ping, env=env, capture_output=True).returncode == 0, 20)
        with as_user(endpoint, tmp_path / "bus", "structure") as s:
            assert "router" in alive_services(s, 2.0)
    finally:
        router.terminate()
        router.wait(10)


def test_a_named_mechanisms_keys_are_owned_as_the_default_ones_are(secured):
    """``obik/<mechanism>/...`` (issue 23, part 3): only the structure service publishes a mechanism's model and
    answers its rollbacks, which only the api and the operator may ask for."""
    endpoint, bus_dir = secured
    keys = topics.mechanism_keys("crane")
    got: queue.Queue = queue.Queue()
    with as_user(endpoint, bus_dir, "api") as api, as_user(endpoint, bus_dir, "structure") as structure:
        sub = api.declare_subscriber(keys.model, lambda s: got.put(s.payload.to_bytes()))
        q = structure.declare_queryable(keys.model_current, lambda query: query.reply(keys.model_current, b"{}"))
        fake = api.declare_queryable(keys.model_current, lambda query: query.reply(keys.model_current, b"fake"))
        time.sleep(0.5)
        for user in ("api", "sim", OPERATOR):
            with as_user(endpoint, bus_dir, user) as other:
                other.put(keys.model, b"forged by " + user.encode())
        time.sleep(0.5)
        assert got.empty(), got.get()
        structure.put(keys.model, b"learned")
        assert got.get(timeout=5) == b"learned"
        for user, answered in (("api", True), (OPERATOR, True), ("tracker", False)):
            with as_user(endpoint, bus_dir, user) as asker:
                replies = [r.ok.payload.to_bytes() for r in asker.get(keys.model_current, timeout=2) if r.ok]
                assert replies == ([b"{}"] if answered else []), (user, replies)
        for key in (fake, q, sub):
            key.undeclare()

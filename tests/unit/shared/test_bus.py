import json

import pytest
import zenoh

from shared import topics
from shared.bus import BusSettings, alive_services, declare_presence, open_session, zenoh_config
from tests.conftest import free_port, wait_for


def _get(conf: zenoh.Config, key: str):
    return json.loads(conf.get_json(key))


def test_defaults_are_a_local_client_without_multicast():
    conf = zenoh_config(BusSettings())
    assert _get(conf, "mode") == "client"
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(conf, "scouting/multicast/enabled") is False


def test_router_settings_map_to_listen_endpoints():
    conf = zenoh_config(BusSettings(mode="router", connect=[], listen=["tcp/127.0.0.1:9999"]))
    assert _get(conf, "mode") == "router"
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:9999"]


def test_settings_come_from_the_environment(monkeypatch):
    monkeypatch.setenv("OBIK_ZENOH_MODE", "peer")
    monkeypatch.setenv("OBIK_ZENOH_CONNECT", '["tcp/127.0.0.1:1234"]')
    monkeypatch.setenv("OBIK_ZENOH_MULTICAST", "true")
    s = BusSettings()
    assert (s.mode, s.connect, s.multicast) == ("peer", ["tcp/127.0.0.1:1234"], True)


def test_invalid_mode_is_rejected(monkeypatch):
    monkeypatch.setenv("OBIK_ZENOH_MODE", "satellite")
    with pytest.raises(ValueError, match="mode"):
        BusSettings()


def test_service_keys():
    assert topics.service("sim") == "obik/service/sim"
    assert topics.service_name(topics.service("sim")) == "sim"
    with pytest.raises(ValueError):
        topics.service("a/b")


def test_presence_appears_and_vanishes_over_a_loopback_router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(BusSettings(mode="router", connect=[], listen=[endpoint])) as router:
        with open_session(BusSettings(connect=[endpoint])) as client:
            token = declare_presence(client, "sim")
            assert wait_for(lambda: alive_services(router, 0.5) == ["sim"], 5)
            token.undeclare()
            assert wait_for(lambda: alive_services(router, 0.5) == [], 5)

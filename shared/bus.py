"""The Zenoh bus: settings, the mapping to ``zenoh.Config``, a session opener and presence (liveliness).

Every service and the CLI read the same bus settings from ``OBIK_ZENOH_*`` environment variables
(``OBIK_ZENOH_MODE``, ``OBIK_ZENOH_CONNECT``, ``OBIK_ZENOH_LISTEN`` as JSON lists, ``OBIK_ZENOH_MULTICAST``;
on a secured bus (:mod:`shared.access`) ``OBIK_ZENOH_USER`` and ``OBIK_ZENOH_PASSWORD_FILE``, and for the router
``OBIK_ZENOH_CONFIG``, the configuration file with its user dictionary and access control).
Multicast scouting is off by default: peers find each other through the endpoints given, which keeps all traffic
on the addresses configured (127.0.0.1 on a laptop, in tests and in CI).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import zenoh
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from shared import topics

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


class BusSettings(BaseSettings):
    """How a process joins the bus. Defaults: a client of the local router on 127.0.0.1:7447."""

    model_config = SettingsConfigDict(env_prefix="OBIK_ZENOH_", frozen=True)

    mode: Literal["client", "peer", "router"] = "client"
    connect: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER])
    listen: list[str] = Field(default_factory=list)
    multicast: bool = False
    connect_timeout_ms: int = -1  # -1: a client waits for its router, so start order does not matter
    user: str | None = None  # on a secured bus: this process's user ...
    password_file: Path | None = None  # ... and the file holding its password
    config: Path | None = None  # a Zenoh configuration file read first (the router's, on a secured bus)


def zenoh_config(settings: BusSettings) -> zenoh.Config:
    """The ``zenoh.Config`` for ``settings`` (unknown keys fail loudly inside zenoh)."""
    conf = zenoh.Config.from_file(str(settings.config)) if settings.config else zenoh.Config()
    if settings.user:
        password = settings.password_file.read_text().strip() if settings.password_file else ""
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(settings.user))  # keeps a dictionary_file
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    conf.insert_json5("mode", json.dumps(settings.mode))
    if settings.connect:
        conf.insert_json5("connect/endpoints", json.dumps(settings.connect))
    if settings.mode == "client":
        conf.insert_json5("connect/timeout_ms", json.dumps(settings.connect_timeout_ms))
    if settings.listen:
        conf.insert_json5("listen/endpoints", json.dumps(settings.listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast))
    conf.insert_json5("timestamping/enabled", "true")  # advanced publishers (the model's history) need it
    return conf


def open_session(settings: BusSettings) -> zenoh.Session:
    """An open Zenoh session; close it (``with`` or ``.close()``)."""
    return zenoh.open(zenoh_config(settings))


def declare_presence(session: zenoh.Session, name: str, keys: topics.Keys = topics.DEFAULT) -> zenoh.LivelinessToken:
    """Announce service ``name`` on ``obik/service/<name>`` (``keys``' mechanism's) until the token is undeclared or
    the process dies."""
    return session.liveliness().declare_token(keys.service(name))


def alive_services(session: zenoh.Session, timeout_s: float = 2.0, keys: topics.Keys = topics.DEFAULT) -> list[str]:
    """Names of the services whose presence tokens are alive now on ``keys``' mechanism's keys, sorted."""
    replies = session.liveliness().get(keys.services_all, timeout=timeout_s)
    names = {keys.service_name(str(r.ok.key_expr)) for r in replies if r.ok is not None}
    return sorted(names)

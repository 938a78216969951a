"""Who may say what on the bus: Zenoh user/password authentication and access control (ACL) for the router.

Every service joins as its own user (its name); ``operator`` is the user of the command line and of the tests.
:func:`setup` writes, into one directory: a password per user (``<user>.password``, random, kept when present),
the router's user dictionary (``users.txt``) and the router's configuration (``router.json5``: the dictionary and
the ACL of :func:`access_control`). A router started with ``OBIK_ZENOH_CONFIG`` pointing there refuses clients
without a valid user and password, and refuses, from every user but the owners below, to:

- put on a service's keys (``obik/model`` and the advanced publisher's ``obik/model/**``, frames, tracks,
  joints, each service's run status) or hold its queryables and liveliness tokens;
- query ``obik/sim/control`` (start or stop a learning run) or ``obik/model/current`` (make a kept model version
  current again): only the api and the operator may; query ``obik/sim/command`` (move the live mechanism): only
  the operator (the command line's servo) may; query an estimate worker (``obik/estimate/<worker>``): only the
  api may (its workers join as the api's user).

The same holds for every named mechanism's keys (``obik/<mechanism>/model``, ...: ``obik/*/...`` in the ACL).
Everything else (subscribing, querying the model, liveliness queries) stays open to authenticated users.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any

from shared import topics

SERVICES = ("sim", "tracker", "structure", "api")
OPERATOR = "operator"
USERS = (*SERVICES, OPERATOR)
ROUTER_USER = "router"


def _owned(keys: topics.Keys) -> dict[str, tuple[str, ...]]:
    """Key expressions of ``keys``' mechanism -> the users that may put there, declare queryables there or hold
    liveliness tokens there."""
    return {
        keys.model: ("structure",),
        f"{keys.model}/**": ("structure",),
        keys.sim_frames: ("sim",),
        keys.sim_control: ("sim",),
        keys.sim_rig: ("sim",),
        keys.sim_live: ("sim",),
        keys.sim_command: ("sim",),
        keys.tracks: ("tracker",),
        keys.joints: ("api",),
        keys.estimate_workers_all: ("api",),  # estimate workers join as the api's user
        **{keys.run_status(s): (s,) for s in SERVICES},
        **{keys.service(s): (s,) for s in SERVICES},
    }


def _queried(keys: topics.Keys) -> dict[str, tuple[str, ...]]:
    """Key expressions of ``keys``' mechanism -> the users that may query them."""
    return {
        keys.sim_control: ("api", OPERATOR),
        keys.model_current: ("api", OPERATOR),
        keys.sim_command: (OPERATOR,),
        keys.estimate_workers_all: ("api",),
    }


# the default mechanism's keys and every named mechanism's (obik/*/...)
OWNED = {**_owned(topics.DEFAULT), **_owned(topics.ANY_MECHANISM)}
QUERIED = {**_queried(topics.DEFAULT), **_queried(topics.ANY_MECHANISM)}

OWNER_MESSAGES = ["put", "delete", "declare_queryable", "reply", "liveliness_token"]


def access_control() -> dict[str, Any]:
    """The router's ``access_control`` section: allow by default; for each owned (or queried) key, deny its
    messages to every user but its owners."""
    grants = [(key, owners, OWNER_MESSAGES) for key, owners in OWNED.items()]
    grants += [(key, askers, ["query"]) for key, askers in QUERIED.items()]
    rules, subjects, policies = [], [], []
    for i, (key, allowed, messages) in enumerate(grants):
        others = [u for u in USERS if u not in allowed]
        rules.append(
            {"id": f"deny{i}", "messages": messages, "flows": ["ingress"], "permission": "deny", "key_exprs": [key]}
        )
        subjects.append({"id": f"others{i}", "usernames": others})
        policies.append({"rules": [f"deny{i}"], "subjects": [f"others{i}"]})
    return {
        "enabled": True,
        "default_permission": "allow",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def password_file(root: Path, user: str) -> Path:
    return Path(root) / f"{user}.password"


def setup(root: Path) -> Path:
    """Write (or complete) the bus credentials and the router configuration under ``root``; returns the router
    configuration's path. Passwords already there are kept, so running it again changes nothing."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    passwords = {}
    for user in (*USERS, ROUTER_USER):
        path = password_file(root, user)
        if not path.exists():
            _write_private(path, secrets.token_urlsafe(24))
        passwords[user] = path.read_text().strip()
    _write_private(root / "users.txt", "".join(f"{u}:{passwords[u]}\n" for u in USERS))
    config = {
        "transport": {
            "auth": {
                "usrpwd": {
                    "user": ROUTER_USER,
                    "password": passwords[ROUTER_USER],
                    "dictionary_file": str((root / "users.txt").resolve()),
                }
            }
        },
        "access_control": access_control(),
    }
    path = root / "router.json5"
    _write_private(path, json.dumps(config, indent=2))
    return path


def _write_private(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)

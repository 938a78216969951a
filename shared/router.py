"""A Zenoh router as a Python session in router mode: stands in for ``zenohd`` where it is not installed.

Run as ``python -m shared.router``; it listens on ``OBIK_ZENOH_LISTEN`` (default ``tcp/127.0.0.1:7447``) and
announces itself as the service ``router``.
"""

from __future__ import annotations

import sys

from shared.bus import DEFAULT_ROUTER, BusSettings
from shared.service import configure_logging, run_service


def router_settings(listen: list[str] | None = None) -> BusSettings:
    base = BusSettings()
    return BusSettings(
        mode="router",
        connect=[],
        listen=listen or base.listen or [DEFAULT_ROUTER],
        multicast=base.multicast,
        config=base.config,
        user=None,  # the router authenticates with its configuration file; OBIK_ZENOH_USER is its healthcheck's
        password_file=None,
    )


def main() -> int:
    configure_logging()
    try:
        return run_service("router", router_settings(), lambda _session, _stop: None)
    except Exception as exc:  # zenoh raises a bare ZError when it cannot listen
        print(f"router: cannot start: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""Local ports for processes started on 127.0.0.1."""

from __future__ import annotations

import random
import socket

# below Linux's ephemeral range (32768-60999): a port picked here cannot be taken meanwhile by the source port of
# some outgoing connection, as an OS-assigned free port can be before its server binds it
LOW, HIGH = 20000, 32000


def free_local_port(rng: random.Random | None = None) -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    rng = rng or random.Random()
    for _ in range(200):
        port = rng.randrange(LOW, HIGH)
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError(f"no free port between {LOW} and {HIGH} on 127.0.0.1")

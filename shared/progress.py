"""Progress of long work on a text stream (stderr): one line rewritten in place on a terminal, a few lines
otherwise."""

from __future__ import annotations

import time
from types import TracebackType
from typing import TextIO


class Progress:
    def __init__(self, label: str, stream: TextIO) -> None:
        self.label = label
        self.stream = stream
        self.start = time.monotonic()
        self._last_decile = -1
        self._tty = stream.isatty()

    def update(self, done: int, total: int) -> None:
        elapsed = time.monotonic() - self.start
        rate = done / elapsed if elapsed > 0 else 0.0
        line = f"{self.label}: {done}/{total} ({rate:.1f}/s)"
        if self._tty:
            self.stream.write("\r" + line)
        elif (decile := 10 * done // max(total, 1)) != self._last_decile:
            self._last_decile = decile
            self.stream.write(line + "\n")
        self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._tty:
            self.stream.write("\n")
        self.stream.flush()

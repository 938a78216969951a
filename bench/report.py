"""Benchmark output: one JSON document on stdout, then a short table on stderr."""

from __future__ import annotations

import json
import sys
from typing import Any


def emit(name: str, results: dict[str, Any]) -> None:
    print(json.dumps({"benchmark": name, **results}, indent=2, default=float))
    width = max(len(k) for k in results)
    sys.stderr.write(f"\n{name}\n")
    for key, value in results.items():
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        sys.stderr.write(f"  {key:<{width}}  {shown}\n")

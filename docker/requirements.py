"""Prints the pinned requirements of ``pyproject.toml`` (the core and the extras named on the command line), one
per line: what the image installs, and what ``docker/download-wheels`` fetches for machines without a package index.

Usage: python3 docker/requirements.py [PYPROJECT] [EXTRA ...]
"""

import sys
import tomllib
from pathlib import Path


def requirements(pyproject: Path, extras: list[str]) -> list[str]:
    meta = tomllib.loads(pyproject.read_text())
    project = meta["project"]
    reqs = list(project["dependencies"])
    for extra in extras:
        reqs += project["optional-dependencies"][extra]
    return reqs + meta["build-system"]["requires"]


if __name__ == "__main__":
    path, *names = sys.argv[1:] or ["pyproject.toml"]
    print("\n".join(requirements(Path(path), names)))

"""The house rules that code review would otherwise have to remember (issue 24): no module of the product over
300 lines, and no private name (``_x``) imported from another module, in the product or its tests."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PRODUCT = sorted(p for d in ("services", "shared") for p in (ROOT / d).rglob("*.py"))
MAX_LINES = 300


@pytest.mark.parametrize("path", PRODUCT, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_is_over_300_lines(path):
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_LINES, f"{path.relative_to(ROOT)} has {lines} lines: split it by job"


def private_imports(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            found += [f"{node.module}.{a.name}" for a in node.names if a.name.startswith("_") and a.name != "__all__"]
    return found


def test_no_private_name_is_imported_across_modules():
    files = [*PRODUCT, *sorted((ROOT / "tests").rglob("*.py")), *sorted((ROOT / "bench").rglob("*.py"))]
    offenders = {str(p.relative_to(ROOT)): names for p in files if (names := private_imports(p))}
    assert offenders == {}

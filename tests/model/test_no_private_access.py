"""No module reaches into another object's private members (``obj._name``): modules talk
through their public methods and ports. Scans onboard/, sim/, groundstation/ (AST); ``self.`` and
``cls.`` are an object's own business."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# Known exceptions (none: the runtime builds its snapshot through the loop's public vehicle_snapshot).
PENDING: set[tuple[str, str]] = set()


def private_accesses(source: str, rel: str) -> list[tuple[str, str]]:
    out = []
    for node in ast.walk(ast.parse(source, rel)):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            out.append((rel, ast.unparse(node)))
    return out


def test_that_no_module_uses_another_objects_private_members():
    found = [hit for top in ("onboard", "sim", "groundstation") for path in sorted((ROOT / top).rglob("*.py"))
             for hit in private_accesses(path.read_text(), path.relative_to(ROOT).as_posix()) if hit not in PENDING]
    assert found == []


def test_that_the_scan_sees_a_private_access_but_not_an_objects_own():
    source = "class A:\n    def f(self, other):\n        self._mine()\n        return other._secret, cls._x\n"
    assert private_accesses(source, "probe.py") == [("probe.py", "other._secret")]

"""The servo's plan model (sigma, rate limit) has one home, onboard/servo/model.py: the firmware's
compiled-in defaults are pinned to it, no other onboard module writes the numbers, and the
simulator (the judge) keeps its own."""
from __future__ import annotations

import ast
import re
from pathlib import Path

from onboard.servo import protocol as p
from onboard.servo.model import SERVO_MODEL

ROOT = Path(__file__).resolve().parents[2]
HOME = ROOT / "onboard" / "servo" / "model.py"
SERVO_NAME = re.compile(r"sigma_m?s$|(^|_)max_rate_m_s$|rate_max_um_s$")


def board_defaults() -> dict[str, int]:
    text = (ROOT / "firmware_servo" / "core" / "board_config.h").read_text()
    return {m[1]: int(m[2]) for m in re.finditer(r"^#define\s+(SC_DEFAULT_\w+)\s+(\d+)u?\b", text, re.MULTILINE)}


def test_that_the_firmware_defaults_equal_the_onboard_servo_model():
    c = board_defaults()
    assert c["SC_DEFAULT_SIGMA_MS"] == SERVO_MODEL.sigma_ms == round(SERVO_MODEL.sigma_s * 1e3)
    assert c["SC_DEFAULT_RATE_MAX_UM_S"] == SERVO_MODEL.max_rate_um_s == round(SERVO_MODEL.max_rate_m_s * 1e6)
    # ... and so does the protocol's twin of the board's configuration
    assert (p.BoardConfig().sigma_ms, p.BoardConfig().rate_max_um_s) == (c["SC_DEFAULT_SIGMA_MS"],
                                                                         c["SC_DEFAULT_RATE_MAX_UM_S"])


def _literal_servo_defaults(path: Path) -> list[str]:
    """Fields, keyword defaults and assignments named like the servo model's, set to a number."""
    found = []
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        pairs = []
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            pairs.append((node.target.id, node.value))
        elif isinstance(node, ast.Assign):
            pairs += [(t.id, node.value) for t in node.targets if isinstance(t, ast.Name)]
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            args = node.args.posonlyargs + node.args.args
            pairs += list(zip([a.arg for a in args[len(args) - len(node.args.defaults):]], node.args.defaults))
            pairs += [(a.arg, d) for a, d in zip(node.args.kwonlyargs, node.args.kw_defaults) if d is not None]
        for name, value in pairs:
            if SERVO_NAME.search(name) and isinstance(value, ast.Constant) and isinstance(value.value, (int, float)) \
                    and not isinstance(value.value, bool):
                found.append(f"{path.relative_to(ROOT)}:{value.lineno} {name} = {value.value}")
    return found


def test_that_no_onboard_module_but_the_servo_model_writes_the_servo_numbers():
    found = [hit for f in sorted((ROOT / "onboard").rglob("*.py")) if f != HOME for hit in _literal_servo_defaults(f)]
    assert found == []
    assert _literal_servo_defaults(HOME), "the scan must see the numbers where they do live"


def test_that_the_simulator_never_imports_the_onboard_servo_model():
    offenders = []
    for f in sorted((ROOT / "sim").rglob("*.py")):
        tree = ast.parse(f.read_text(), str(f))
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [f"{node.module}.{a.name}" for a in node.names] if isinstance(node, ast.ImportFrom) else [])
            offenders += [f"{f.relative_to(ROOT)}: {n}" for n in names
                          if n.startswith("onboard.servo.model") or n.endswith((".ServoPlanModel", ".SERVO_MODEL"))]
    assert offenders == []

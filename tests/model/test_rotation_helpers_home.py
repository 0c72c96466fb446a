"""Rotation helpers (quaternion → matrix, yaw from a quaternion, R_z, the yaw quaternion) live in
onboard/frames.py only. The scan reads every module of the product (onboard/, sim/,
groundstation/) as normalised source (ast.unparse) and looks for the helpers' bodies, whatever
the variable names, and for functions named like them. The simulator has its own physics but
imports this pure math (not controller knowledge). Tests may keep independent oracles."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import casadi as ca
import numpy as np

from onboard import frames
from onboard.model import dynamics

ROOT = Path(__file__).resolve().parents[2]
HOME = ROOT / "onboard" / "frames.py"
BODIES = {
    "quaternion → matrix": re.compile(r"1 - 2 \* \((\w+) \* \1 \+ (\w+) \* \2\)(?s:.*)1 - 2 \* \((\w+) \* \3 \+ (\w+) \* \4\)"),
    "yaw from quaternion": re.compile(r"a(?:rc)?tan2\(2 \* \(\w+ \* \w+ \+ \w+ \* \w+\), 1 - 2 \* \("),
    "R_z": re.compile(r"\[\[(\w+), -(\w+), 0(?:\.0)?\], \[\2, \1, 0(?:\.0)?\], \[0(?:\.0)?, 0(?:\.0)?, 1(?:\.0)?\]\]"),
    "yaw quaternion": re.compile(r"\[[\w.]*cos\((\w+) / 2\), 0(?:\.0)?, 0(?:\.0)?, [\w.]*sin\(\1 / 2\)\]"),
}
NAMES = re.compile(r"^_?(quat_to_rot(mat)?|rot(mat)?_from_quat|rot_?z|yaw_of|yaw_from_quat|quat_from_yaw|yaw_quat)$")
# The symbolic (CasADi) rotation of the NMPC's model cannot call numpy; pinned below instead.
# The realistic plant's derivative unrolls the rotation into plain floats for speed (500 Hz in
# real time); tests/sim compare it with the numpy path (_wrench), which uses the one home.
SYMBOLIC = {("onboard/model/dynamics.py", "quat_to_rot"), ("sim/physics.py", "_xdot_fast")}


def product_modules():
    for top in ("onboard", "sim", "groundstation"):
        yield from sorted((ROOT / top).rglob("*.py"))


def copies_in(path: Path) -> list[str]:
    rel = path.relative_to(ROOT).as_posix()
    tree = ast.parse(path.read_text(), rel)
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, (ast.FunctionDef, ast.Lambda, ast.Module)):
            continue
        if isinstance(node, ast.FunctionDef) and (rel, node.name) in SYMBOLIC:
            continue
        if isinstance(node, ast.FunctionDef) and NAMES.match(node.name):
            found.append(f"{rel}:{node.lineno} def {node.name}")
        body = node.body if isinstance(node, ast.Module) else [node]
        if isinstance(node, ast.Module):   # module-level code outside functions
            body = [n for n in body if not isinstance(n, (ast.FunctionDef, ast.ClassDef))]
        text = "\n".join(ast.unparse(n) for n in body) if isinstance(body, list) else ast.unparse(body)
        for what, pattern in BODIES.items():
            if pattern.search(text):
                found.append(f"{rel}:{getattr(node, 'lineno', 1)} {what}")
    return sorted(set(found))


def test_that_the_rotation_helpers_have_no_second_copy_in_the_tree():
    copies = [hit for path in product_modules() if path != HOME for hit in copies_in(path)]
    assert copies == []


def test_that_the_scan_finds_the_helpers_where_they_live():
    found = " ".join(copies_in(HOME))
    for what in BODIES:
        assert what in found, what   # a scan that sees nothing would pass vacuously


def test_that_the_symbolic_model_rotation_equals_the_one_home():
    rng = np.random.default_rng(3)
    for q in rng.normal(size=(5, 4)):
        q /= np.linalg.norm(q)
        symbolic = np.array(ca.DM(dynamics.quat_to_rot(ca.DM(q))))
        np.testing.assert_allclose(symbolic, frames.rotmat_from_quat(q), atol=1e-12)
        yaw = frames.yaw_from_quat(q)
        level = frames.rotmat_from_quat(frames.quat_from_yaw(yaw))
        np.testing.assert_allclose(level, frames.rot_z(yaw), atol=1e-12)
        heading = frames.rotmat_from_quat(q)[:2, 0]
        assert np.isclose(np.arctan2(heading[1], heading[0]), yaw, atol=1e-9)

"""The README's "Flying it" walkthrough, run as written: its commands are parsed from README.md
and run in order in a scratch folder that sees the repository's config/, missions/ and sim/
(the paths the README uses). The two servers run in the background, the pty comes from the sim's
status file, ``watch`` runs under a timeout. The walkthrough uses the default ports (MAVLink UDP
14540/14550, Zenoh TCP 7447, the mocap TCP 22223): the test fails with a clear message when one
is taken."""
from __future__ import annotations

import json
import os
import re
import shlex
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim.hil import Proc
from .conftest import REPO_ROOT, wait_until

pytestmark = pytest.mark.hil

SERVERS = ("ringrotor-sim vehicle", "ringrotor-onboard run")
DEFAULT_PORTS = ((socket.SOCK_DGRAM, 14540), (socket.SOCK_DGRAM, 14550), (socket.SOCK_STREAM, 7447),
                 (socket.SOCK_STREAM, 22223))   # MAVLink, Zenoh, the mocap (QTM RT)


def walkthrough_commands(readme: Path) -> list[str]:
    """The shell lines of the first ```sh block under '## Flying it', comments stripped."""
    text = readme.read_text()
    section = text.split("## Flying it", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    return [line.split("#", 1)[0].strip() for line in block.splitlines() if line.split("#", 1)[0].strip()]


def _port_taken(kind: int, port: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:   # a listener's TIME_WAIT leftovers do not block a new one
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


def test_that_the_readme_walkthrough_run_as_written_completes_the_gap_mission_without_collision(tmp_path):
    cmds = walkthrough_commands(REPO_ROOT / "README.md")
    assert [c for c in cmds if c.startswith(SERVERS)] and any(" mission run " in c for c in cmds), cmds
    taken = [p for kind, p in DEFAULT_PORTS if _port_taken(kind, p)]
    assert not taken, f"the walkthrough needs the default ports; in use: {taken}"
    for d in ("config", "missions", "sim"):
        (tmp_path / d).symlink_to(REPO_ROOT / d)
    env = {"PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    servers: list[Proc] = []
    results: dict[str, subprocess.CompletedProcess] = {}
    try:
        for i, cmd in enumerate(cmds):
            if "<pty from st.json>" in cmd:
                pty = json.loads((tmp_path / "st.json").read_text())["servo_pty"]
                cmd = cmd.replace("<pty from st.json>", shlex.quote(pty))
            if cmd.startswith(SERVERS):
                servers.append(Proc(f"step{i}", shlex.split(cmd), tmp_path / f"step{i}.log",
                                    env=env, cwd=tmp_path))
                if cmd.startswith("ringrotor-sim vehicle"):
                    wait_until(lambda: (tmp_path / "st.json").exists() and json.loads(
                        (tmp_path / "st.json").read_text()).get("servo_pty"), 30.0, "the sim's status file")
                else:
                    wait_until(lambda: "running (" in servers[-1].output() or not servers[-1].alive(),
                               120.0, "the onboard service")
                    assert servers[-1].alive(), servers[-1].output()
                continue
            if cmd.startswith("ringrotor-gs watch"):
                cmd = f"timeout -s INT 10 {cmd}"

            def shell(cmd=cmd):
                return subprocess.run(["bash", "-c", cmd], cwd=tmp_path, env={**os.environ, **env},
                                      capture_output=True, text=True, timeout=240)

            results[cmd] = shell()
            if cmd.endswith("fleet"):   # as a user would: again until the vehicle reports telemetry
                deadline = time.monotonic() + 90.0
                while "no telemetry yet" in results[cmd].stdout + "no telemetry yet" * (
                        "rr1" not in results[cmd].stdout) and time.monotonic() < deadline:
                    time.sleep(1.0)
                    results[cmd] = shell()
            if " mission run " in cmd:
                time.sleep(1.0)   # the sim's status file refreshes every 0.2 s
        status = json.loads((tmp_path / "st.json").read_text())
    finally:
        codes = [p.stop() for p in reversed(servers)]
    out = {c: (r.returncode, r.stdout[-1500:] + r.stderr[-1500:]) for c, r in results.items()}
    run = next(r for c, r in results.items() if " mission run " in c)
    assert run.returncode == 0 and "completed" in run.stdout, out
    assert status["world"]["name"] == "gap_horizontal" and status["world"]["collisions"] == 0, status["world"]
    assert not status["crashed"] and status["failures"] == []
    assert status["world"]["min_clearance_m"]["slot"] > 0.0
    for cmd, r in results.items():
        expected = (124, 130, 0) if "watch" in cmd else (0,)
        assert r.returncode in expected, (cmd, out[cmd])
    assert "rr1" in next(r.stdout for c, r in results.items() if c.endswith("fleet"))
    assert codes == [0, 0], [p.output() for p in servers]   # both servers stop cleanly

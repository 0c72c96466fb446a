"""``ringrotor-gs view`` and the Foxglove side of the flight log, without a flying vehicle: the
schemas and layout derived from foxglove-sdk, the bind policy, and a recorded flight served over
Foxglove's WebSocket protocol to a client of ours."""
from __future__ import annotations

import json
import shlex
import socket
import subprocess
import sys
import time
import types

import numpy as np
import pytest

from onboard.interface import foxglove as fx
from sim.hil import REPO_ROOT, Proc, free_port
from sim.hil_demo import view_command


def test_that_the_committed_foxglove_schemas_are_derived_from_the_installed_sdk():
    from groundstation.view.schemagen import derive

    committed = json.loads(fx.SCHEMA_FILE.read_text())
    assert committed == derive()
    scene = committed[fx.SCENE_UPDATE]["properties"]["entities"]["items"]["properties"]
    assert {"frame_id", "frame_locked", "cubes", "cylinders", "lines", "texts"} <= set(scene)
    assert committed[fx.SCENE_UPDATE]["properties"]["entities"]["items"]["properties"]["timestamp"]["title"] == "time"


def test_that_the_layout_is_the_generated_one_and_reads_only_topics_that_logs_and_the_live_view_serve():
    from groundstation.view.layout import LAYOUT_FILE, build, topics_used
    from groundstation.view.live import PLOT_TOPICS
    from onboard.service.flightlog import CHANNELS, FOXGLOVE_CHANNELS

    layout = json.loads(LAYOUT_FILE.read_text())
    assert layout == build()
    used = topics_used(layout)
    assert used <= set(CHANNELS) | set(FOXGLOVE_CHANNELS)
    assert used <= {f"/{t}" for t in PLOT_TOPICS} | set(FOXGLOVE_CHANNELS) - {"/tf"}
    thrust = layout["configById"]["Plot!thrusts"]["paths"]
    assert any(p["value"] == "/limits.thrust_max_n" for p in thrust)


def test_that_view_refuses_a_network_bind_without_allow_insecure_and_opens_nothing():
    res = subprocess.run([sys.executable, "-m", "groundstation.cli", "view", "--bind", "0.0.0.0", "--port", "0"],
                         cwd=REPO_ROOT, capture_output=True, text=True, timeout=30)
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and "--allow-insecure" in res.stderr, res.stderr


def conforms(value, schema: dict, where: str = "$") -> list[str]:
    """Where ``value`` breaks a (Foxglove-style) JSON Schema: types, required keys, consts."""
    if "oneOf" in schema:
        return [] if any(value == o.get("const") for o in schema["oneOf"]) else [f"{where}: {value!r} not allowed"]
    kind = schema.get("type")
    if kind == "object":
        if not isinstance(value, dict):
            return [f"{where}: not an object"]
        errs = [f"{where}: missing {k}" for k in schema.get("required", []) if k not in value]
        for k, sub in schema.get("properties", {}).items():
            if k in value:
                errs += conforms(value[k], sub, f"{where}.{k}")
        return errs
    if kind == "array":
        if not isinstance(value, list):
            return [f"{where}: not an array"]
        return [e for i, v in enumerate(value) for e in conforms(v, schema["items"], f"{where}[{i}]")]
    checks = {"number": (int, float), "integer": (int,), "string": (str,), "boolean": (bool,)}
    if kind in checks and (not isinstance(value, checks[kind]) or (kind != "boolean" and isinstance(value, bool))):
        return [f"{where}: {value!r} is not a {kind}"]
    if "minimum" in schema and value < schema["minimum"]:
        return [f"{where}: {value!r} below {schema['minimum']}"]
    return []


def _record(path, steps: int = 80) -> None:
    """A short flight log written by the service's own writer and scene recorder."""
    from onboard.model import VehicleModel
    from onboard.service.flightlog import FlightLogWriter
    from onboard.service.scene_log import SceneLog

    with FlightLogWriter(path) as fl:
        scene = SceneLog(fl, VehicleModel.default(), "rr7")
        t0 = time.monotonic()
        for i in range(steps):
            now = t0 + 0.01 * i
            pos = np.array([0.01 * i, 0.0, 1.0])
            est = types.SimpleNamespace(pos_enu_m=pos, quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]))
            ref = types.SimpleNamespace(pos_enu_m=np.tile(pos, (21, 1)))
            fl.log("/state", now, {"pos_enu_m": pos, "quat_wxyz": est.quat_wxyz})
            scene.step(now, est, ref, np.full(4, 4.0), 0.414 - 0.001 * i, None)
            time.sleep(0.01)
        scene.event("fault", "a test fault")


def test_that_view_log_as_make_demo_prints_it_serves_a_recorded_flight_with_foxglove_schemas(tmp_path):
    from groundstation.view.wsclient import FoxgloveClient

    log_path = tmp_path / "flight.mcap"
    _record(log_path)
    port = free_port(socket.SOCK_STREAM)
    # the command `make demo` prints for its logs, as the installed `ringrotor-gs` would run it
    prog, *demo_args = shlex.split(view_command(log_path))
    assert prog == "ringrotor-gs"
    view = Proc("view", [sys.executable, "-m", "groundstation.cli", *demo_args, "--port", str(port), "--speed", "1",
                         "--world", "sim/worlds/hole_vertical.toml"], tmp_path / "view.log")
    got: dict[str, list] = {}
    try:
        deadline = time.monotonic() + 20
        while "serving" not in view.output():
            assert view.alive() and time.monotonic() < deadline, view.output()
            time.sleep(0.05)
        with FoxgloveClient(f"ws://127.0.0.1:{port}") as c:
            end = time.monotonic() + 20
            c.run(lambda topic, t, payload, rx: got.setdefault(topic, []).append(json.loads(payload)),
                  lambda: "/log" in got or time.monotonic() > end)
            assert c.server_info["metadata"]["fg-library"].startswith("foxglove-sdk-python")
            schemas = c.advertised
    finally:
        view.stop()
    assert schemas["/tf"] == fx.FRAME_TRANSFORMS and schemas["/scene"] == fx.SCENE_UPDATE
    assert schemas["/log"] == fx.LOG and schemas["/state"] == "state"
    xs = [m["transforms"][0]["translation"]["x"] for m in got["/tf"]]
    assert got["/tf"][0]["transforms"][0]["child_frame_id"] == "rr7/body" and np.all(np.diff(xs) > 0)
    assert any(e["id"] == "world/frame/frame" for e in got["/world"][-1]["entities"])   # the --world hole
    assert got["/log"][0]["level"] == fx.ERROR and "a test fault" in got["/log"][0]["message"]
    # every message of the 3D scene is what Foxglove's schema asks for
    fox = json.loads(fx.SCHEMA_FILE.read_text())
    for topic, name in (("/tf", fx.FRAME_TRANSFORMS), ("/scene", fx.SCENE_UPDATE), ("/path", fx.SCENE_UPDATE),
                        ("/world", fx.SCENE_UPDATE), ("/log", fx.LOG)):
        errors = [e for msg in got[topic] for e in conforms(msg, fox[name])]
        assert not errors, (topic, errors[:5])


def test_that_a_recorded_scene_draws_the_vehicle_at_the_logged_pose_and_size(tmp_path):
    """The service's writer and scene recorder on a morphing, moving vehicle, read back with the
    independent ``mcap`` reader (the HIL test does the same on a real flight)."""
    from mcap.reader import make_reader

    path = tmp_path / "flight.mcap"
    _record(path)
    by_topic: dict[str, list] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=["/tf", "/scene", "/state"]):
            by_topic.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data), schema.name))
    assert {s for _, _, s in by_topic["/tf"]} == {fx.FRAME_TRANSFORMS}
    states = by_topic["/state"]
    for t, m, _ in by_topic["/tf"]:
        prev = [s for s in states if s[0] <= t][-1][1]     # the step's /state, logged just before
        tr = m["transforms"][0]["translation"]
        assert [tr["x"], tr["y"], tr["z"]] == prev["pos_enu_m"]
    sizes = []
    for t, m, _ in by_topic["/scene"]:
        veh = next(e for e in m["entities"] if e["id"] == "rr7/vehicle")
        extent = max(abs(c["pose"]["position"][k]) + c["size"][k] / 2 for c in veh["cubes"][:8] for k in "xy")
        sizes.append((2 * extent, float(dict((kv["key"], kv["value"]) for kv in veh["metadata"])["size_m"])))
    sizes = np.array(sizes)
    assert np.abs(sizes[:, 0] - sizes[:, 1]).max() < 1.5e-3 and np.ptp(sizes[:, 1]) > 0.05   # it morphed


def test_that_the_live_relay_turns_telemetry_and_events_into_the_scene_plots_and_log(tmp_path):
    """FleetRelay fed as the Zenoh callbacks feed it, recorded by foxglove-sdk's own MCAP sink."""
    import foxglove

    from groundstation.view.live import FleetRelay, Publisher
    from onboard.comms.station import Presence, VehiclePresence
    from onboard.interface.schemas import Event, EventKind, PayloadState, Pose, Telemetry
    from onboard.model import VehicleModel
    from onboard.service.flightlog import read_flight_log

    ctx = foxglove.Context()
    out = tmp_path / "live.mcap"
    writer = foxglove.open_mcap(out, context=ctx)
    pub = Publisher(ctx)
    relay = FleetRelay(pub, VehicleModel.default())
    box = PayloadState(attached=True, mass_kg=0.2, shape="box", dimensions_m=(0.19, 0.12, 0.35),
                       offset_body_m=(0.0, 0.01, 0.0))
    for i in range(30):
        relay.on_telemetry(Telemetry(vehicle_id="rr9", t_s=float(i), pose=Pose((0.1 * i, 0.0, 1.0)), size_m=0.33,
                                     payload=box, path_ahead_enu_m=[(0.1 * i + 0.05, 0.0, 1.0), (0.1 * i + 0.3, 0.0, 1.0)]))
        time.sleep(0.01)
    relay.on_event(Event(vehicle_id="rr9", kind=EventKind.FAULT, t_s=3.0, message="motor 2 weak"))
    relay.on_presence(VehiclePresence("rr9", Presence.LOST, 3.1))
    deadline = time.monotonic() + 10
    while relay.handled < 32 and time.monotonic() < deadline:
        time.sleep(0.02)
    relay.close()
    pub.close()
    writer.close()
    log = read_flight_log(out)
    veh = next(e for e in log["/scene"].messages[-1]["entities"] if e["id"] == "rr9/vehicle")
    payload = [c for c in veh["cubes"] if c["size"] == {"x": 0.19, "y": 0.12, "z": 0.35}]
    assert len(payload) == 1 and payload[0]["pose"]["position"]["y"] == 0.01
    assert log["/tf"].messages[-1]["transforms"][0]["translation"]["x"] == pytest.approx(2.9)
    assert log["/rr9/tracking"].array("error_m")[-1] == pytest.approx(0.05)
    assert log["/size"].array("size_m")[-1] == pytest.approx(0.33)   # the focused (first) vehicle, unprefixed
    levels = [(m["level"], m["message"]) for m in log["/log"].messages]
    assert (fx.ERROR, "fault: motor 2 weak") in levels and any("lost" in m for _, m in levels)
    assert log["/rr9/links"].messages[-1]["zenoh"]["state"] == "lost"

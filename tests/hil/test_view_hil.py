"""The flight in Foxglove, end to end: two HIL vehicles behind a Zenoh router, ``ringrotor-gs
view`` relaying them over Foxglove's WebSocket protocol to a client of ours (the ``websockets``
package), one vehicle flying; then that vehicle's flight log read with the independent ``mcap``
reader. One flight serves both tests (module fixture)."""
from __future__ import annotations

import json
import os
import socket
import sys
import threading
import time

import numpy as np
import pytest

from sim.hil import HilRig, Proc, RigConfig, free_port

pytestmark = pytest.mark.hil

MISSION = ('schema_version = 1\nmission_id = "view"\n'
           '[[steps]]\ntype = "takeoff"\naltitude_m = 0.8\n'
           '[[steps]]\ntype = "goto"\npos_enu_m = [1.2, 0.0, 0.8]\nspeed_m_s = 0.6\n'
           '[[steps]]\ntype = "morph"\nsize_m = 0.30\n'
           '[[steps]]\ntype = "land"\n')


def _sample_sim(rig: HilRig, out: list, stop: threading.Event) -> None:
    """(mtime of the status file = when the sim wrote that state, position, velocity)."""
    last = None
    while not stop.is_set():
        try:
            st = os.stat(rig.sim_status_path)
            if st.st_mtime_ns != last:
                data = json.loads(rig.sim_status_path.read_text())
                last = st.st_mtime_ns
                out.append((st.st_mtime_ns / 1e9, data["pos_enu_m"], data["vel_enu_m_s"]))
        except (FileNotFoundError, json.JSONDecodeError, KeyError):
            pass
        time.sleep(0.005)


def _client(url: str, got: dict, stop: threading.Event) -> None:
    from groundstation.view.wsclient import FoxgloveClient

    def on_message(topic, log_time, payload, rx):
        if topic == "/tf":
            for tr in json.loads(payload)["transforms"]:
                t = tr["translation"]
                got["tf"].setdefault(tr["child_frame_id"], []).append((rx, t["x"], t["y"], t["z"]))
        elif topic == "/scene":
            for ent in json.loads(payload)["entities"]:
                got["entities"].add(ent["id"])
        got["topics"].add(topic)

    with FoxgloveClient(url) as c:
        got["schemas"] = c.advertised
        c.run(on_message, stop.is_set)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    from onboard.comms.router import RouterProcess

    tmp = tmp_path_factory.mktemp("view")
    mission = tmp / "view.toml"
    mission.write_text(MISSION)
    port = free_port(socket.SOCK_STREAM)
    got = {"tf": {}, "entities": set(), "topics": set(), "schemas": {}}
    sim_samples: list = []
    stop = threading.Event()
    fast_status = {"sim": {"status_period_s": 0.05}}
    with RouterProcess(free_port(socket.SOCK_STREAM)) as router:
        via = {"zenoh": {"connect": [router.endpoint]}}
        view = Proc("view", [sys.executable, "-m", "groundstation.cli", "view", "--zenoh-connect", router.endpoint,
                             "--port", str(port), "--world", "sim/worlds/gap_horizontal.toml"], tmp / "view.log")
        threads = []
        try:
            deadline = time.monotonic() + 30
            while "relaying the fleet" not in view.output():
                assert view.alive(), view.output()
                assert time.monotonic() < deadline, view.output()
                time.sleep(0.05)
            # estimate "truth" (+5 ms): the lag measured is the view's and the service's, not that of
            # the vision-fusion chain (mocap -> service -> EV fusion), which the HIL benches measure
            with HilRig(RigConfig(workdir=tmp / "a", vehicle_id="rr-a", servo_board="shared-lib", service=via,
                                  estimate="truth")) as a, \
                    HilRig(RigConfig(workdir=tmp / "b", vehicle_id="rr-b", servo_board="shared-lib", service=via,
                                     sim=fast_status, estimate="truth")) as b:
                threads = [threading.Thread(target=_client, args=(f"ws://127.0.0.1:{port}", got, stop), daemon=True),
                           threading.Thread(target=_sample_sim, args=(b, sim_samples, stop), daemon=True)]
                for t in threads:
                    t.start()
                for _ in range(2):   # a loaded machine can miss the arming handshake: not what is tested here
                    res = a.gs("mission", "run", "rr-b", str(mission), "--zenoh-connect", router.endpoint,
                               "--timeout-s", "5")
                    if res.returncode == 0 or "could not start" not in res.stdout:
                        break
                assert res.returncode == 0, res.stdout + res.stderr
                time.sleep(0.5)
                stop.set()
                a.stop_service()
                b.stop_service()
                log_b = b.flight_logs()[-1]
        finally:
            stop.set()
            for t in threads:
                t.join(5)
            view_output = view.output(None)
            view.stop()
    return {"got": got, "sim": sim_samples, "log": log_b, "view_output": view_output}


def _lags_s(live: np.ndarray, sim: list, min_speed_m_s: float = 0.2, max_miss_m: float = 0.03) -> np.ndarray:
    """For each sim sample while moving: when the live track passed closest to that position,
    minus when the sim was there."""
    t, p = live[:, 0], live[:, 1:]
    lags = []
    for ts, q, v in sim:
        if np.linalg.norm(v) < min_speed_m_s:
            continue
        k = np.flatnonzero((t >= ts - 0.5) & (t <= ts + 1.0))
        if len(k) < 2:
            continue
        best = (np.inf, None)
        for i in k[:-1]:
            d = p[i + 1] - p[i]
            s = float(np.clip(np.dot(np.subtract(q, p[i]), d) / max(np.dot(d, d), 1e-12), 0.0, 1.0))
            dist = float(np.linalg.norm(p[i] + s * d - q))
            if dist < best[0]:
                best = (dist, t[i] + s * (t[i + 1] - t[i]))
        if best[0] <= max_miss_m:
            lags.append(best[1] - ts)
    return np.array(lags)


def test_that_the_live_view_follows_the_flying_sim_within_100_ms_and_names_both_vehicles(flight):
    got = flight["got"]
    assert got["schemas"].get("/tf") == "foxglove.FrameTransforms", got["schemas"]
    assert got["schemas"].get("/scene") == "foxglove.SceneUpdate"
    assert got["schemas"].get("/world") == "foxglove.SceneUpdate"   # the --world walls
    # two vehicles, each in its own frame and namespace
    assert {"rr-a/body", "rr-b/body"} <= set(got["tf"]), sorted(got["tf"])
    assert {"rr-a/vehicle", "rr-b/vehicle"} <= got["entities"]
    assert {"/rr-a/size", "/rr-b/size", "/rr-b/thrusts", "/rr-b/mission_status"} <= got["topics"]
    live = np.array(got["tf"]["rr-b/body"])
    assert live[:, 3].max() > 0.7, "the flying vehicle never showed up in the air"
    lags = _lags_s(live, flight["sim"])
    assert len(lags) >= 20, f"only {len(lags)} matched samples while moving"
    print(f"live lag over {len(lags)} samples: median {np.median(lags) * 1e3:.0f} ms, "
          f"p90 {np.percentile(lags, 90) * 1e3:.0f} ms")
    assert 0.0 <= np.median(lags) <= 0.100, np.percentile(lags, [10, 50, 90])
    # the parked vehicle stayed on the ground in the view as well
    assert np.array(got["tf"]["rr-a/body"])[:, 3].max() < 0.05


def test_that_the_flight_log_carries_the_3d_scene_whose_poses_match_state_and_size(flight):
    from mcap.reader import make_reader

    with open(flight["log"], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        by_topic = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
        assert by_topic["/tf"].name == "foxglove.FrameTransforms" and by_topic["/tf"].encoding == "jsonschema"
        assert by_topic["/scene"].name == "foxglove.SceneUpdate"
        assert by_topic["/log"].name == "foxglove.Log"
        msgs: dict[str, list] = {}
        for _, channel, message in reader.iter_messages(topics=["/tf", "/scene", "/state", "/size", "/world"]):
            msgs.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    # poses: each transform is the /state of its control step, logged just after it by the same thread
    state_t = np.array([t for t, _ in msgs["/state"]])
    state_p = np.array([m["pos_enu_m"] for _, m in msgs["/state"]])
    state_q = np.array([m["quat_wxyz"] for _, m in msgs["/state"]])
    errs, flying = [], 0
    for t, m in msgs["/tf"]:
        (tr,) = m["transforms"]
        assert tr["parent_frame_id"] == "world" and tr["child_frame_id"] == "rr-b/body"
        i = int(np.searchsorted(state_t, t, side="right")) - 1
        assert 0 <= t - state_t[i] < 50e6  # ns: the same step (a loaded machine may deschedule it)
        p = [tr["translation"][k] for k in "xyz"]
        q = [tr["rotation"][k] for k in "wxyz"]
        errs.append(max(np.abs(np.subtract(p, state_p[i])).max(), np.abs(np.subtract(q, state_q[i])).max()))
        flying += p[2] > 0.5
    assert max(errs) < 1e-6 and flying > 50
    # ring size: the modules' outer extent in the body frame is the measured size at that instant
    size_t = np.array([t for t, _ in msgs["/size"]])
    size = np.array([m["size_m"] for _, m in msgs["/size"]])
    drawn = []
    for t, m in msgs["/scene"]:
        (veh,) = [e for e in m["entities"] if e["id"] == "rr-b/vehicle"]
        assert veh["frame_id"] == "rr-b/body" and veh["frame_locked"]
        modules = veh["cubes"][:8]
        extent = max(abs(c["pose"]["position"][k]) + c["size"][k] / 2 for c in modules for k in "xy")
        i = int(np.argmin(np.abs(size_t - t)))
        drawn.append((2 * extent, size[i]))
    drawn = np.array(drawn)
    assert np.abs(drawn[:, 0] - drawn[:, 1]).max() < 1.5e-3   # drawn to the millimetre
    assert drawn[:, 1].min() < 0.31 and drawn[:, 1].max() > 0.41   # it morphed L -> 0.30 m
    assert msgs.get("/world"), "the mission's geometry is missing"

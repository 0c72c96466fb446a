"""The MCAP flight log: writer, kill -9 tolerance, reader, ``log plot``."""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from groundstation.cli import main as gs_main
from onboard.service.flightlog import CHANNELS, FlightLogWriter, read_flight_log

WRITER_100HZ = """
import sys, time
from onboard.service.flightlog import FlightLogWriter
w = FlightLogWriter(sys.argv[1])
print("started", flush=True)
t0 = time.monotonic(); k = 0
while True:
    k += 1
    w.log("/state", k / 100, {"pos_enu_m": [k, 0, 1], "vel_enu_m_s": [0, 0, 0],
                              "quat_wxyz": [1, 0, 0, 0], "rate_flu_rad_s": [0, 0, 0]})
    w.log("/thrusts", k / 100, {"thrusts_n": [4.1, 4.1, 4.1, 4.1]})
    time.sleep(max(0.0, t0 + k / 100 - time.monotonic()))
"""


def test_that_a_killed_writer_loses_at_most_the_last_second(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", WRITER_100HZ, str(path)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "started"
        time.sleep(2.3)
        killed_at_s = time.time()
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(5)
        proc.stdout.close()
    flog = read_flight_log(path)
    assert flog.truncated
    state = flog["/state"]
    last_s = state.log_time_ns[-1] / 1e9
    assert killed_at_s - last_s <= 1.0, f"lost {killed_at_s - last_s:.2f} s"
    assert len(state) >= 100  # more than a second of data survived, in order
    assert np.all(np.diff(state.array("pos_enu_m")[:, 0]) == 1)


def test_that_reading_chosen_topics_decodes_only_those(tmp_path):
    path = tmp_path / "topics.mcap"
    with FlightLogWriter(path) as w:
        for k in range(50):
            w.log("/size", k * 0.01, {"size_m": 0.4})
            w.log("/thrusts", k * 0.01, {"thrusts_n": [4.0, 4.0, 4.0, 4.0]})
    flog = read_flight_log(path, topics=("/size", "/events"))
    assert len(flog["/size"]) == 50 and len(flog["/thrusts"]) == 0
    assert set(flog.topics) == {"/size", "/events"} and len(flog["/events"]) == 0
    assert len(read_flight_log(path)["/thrusts"]) == 50


def test_that_a_closed_log_holds_every_message_with_its_json_schema(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "closed.mcap"
    with FlightLogWriter(path) as w:
        for k in range(500):
            assert w.log("/size", k * 0.01, {"size_m": 0.414 - k * 1e-4, "target_m": 0.3,
                                              "predicted_m": None})
        w.log("/events", 5.0, {"kind": "fault", "message": "x", "data": {"n": np.int64(3)}})
    flog = read_flight_log(path)
    assert not flog.truncated and len(flog["/size"]) == 500 and w.dropped == 0
    size = flog["/size"]
    assert size.array("size_m")[-1] == pytest.approx(0.414 - 499e-4)
    assert math.isnan(size.array("predicted_m")[0])
    assert flog["/events"].messages[0]["data"] == {"n": 3}
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(CHANNELS) <= set(topics)
    schema = json.loads(summary.schemas[topics["/size"].schema_id].data)
    assert summary.schemas[topics["/size"].schema_id].encoding == "jsonschema"
    assert "size_m" in schema["properties"] and topics["/size"].message_encoding == "json"


def test_that_logging_never_blocks_and_counts_drops(tmp_path):
    with FlightLogWriter(tmp_path / "burst.mcap", queue_size=16) as w:
        t0 = time.perf_counter()
        results = [w.log("/thrusts", k, {"thrusts_n": [1, 2, 3, 4]}) for k in range(5000)]
        elapsed = time.perf_counter() - t0
    assert elapsed < 0.5
    assert w.dropped == results.count(False) > 0
    assert len(read_flight_log(tmp_path / "burst.mcap")["/thrusts"]) == results.count(True)


def _synthetic_log(path):
    """A figure-8 with a grasp in the middle, as the onboard service would log it."""
    with FlightLogWriter(path) as w:
        for k in range(600):
            t = k * 0.01
            ref = [1.5 * math.sin(t), 0.75 * math.sin(2 * t), 1.0]
            pos = [ref[0] + 0.02 * math.sin(5 * t), ref[1] + 0.01, ref[2] - 0.01]
            attached = 2.0 <= t < 4.0
            w.log("/reference", t, {"pos_enu_m": ref})
            w.log("/state", t, {"pos_enu_m": pos, "vel_enu_m_s": [0, 0, 0],
                                "quat_wxyz": [1, 0, 0, 0], "rate_flu_rad_s": [0, 0, 0]})
            w.log("/size", t, {"size_m": 0.35 + 0.06 * math.cos(t), "target_m": 0.35})
            base = 4.6 if attached else 4.1
            w.log("/thrusts", t, {"thrusts_n": [base + 0.1 * i for i in range(4)]})
            w.log("/payload", t, {"attached": attached, "mass_kg": 0.2 if attached else 0.0})


def test_that_log_plot_writes_the_figures(tmp_path, capsys):
    path = tmp_path / "flight.mcap"
    _synthetic_log(path)
    out = tmp_path / "figs"
    assert gs_main(["log", "plot", str(path), "--out", str(out)]) == 0
    names = {p.name for p in out.glob("*.png")}
    assert names == {"trajectory_3d.png", "trajectory_2d.png", "size.png", "thrusts.png",
                     "tracking_error.png"}
    for p in out.glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    assert gs_main(["log", "plot", str(tmp_path / "none.mcap")]) == 2


def test_that_a_long_flight_log_rotates_into_readable_parts_with_every_message(tmp_path):
    """MCAP keeps its index in memory until a file is finished: long runs rotate files."""
    import time as _time

    from onboard.service.flightlog import FlightLogWriter, read_flight_log

    w = FlightLogWriter(tmp_path / "flight.mcap", flush_interval_s=0.05, max_file_s=0.2)
    n = 0
    t_end = _time.monotonic() + 1.0
    while _time.monotonic() < t_end:
        w.log("/thrusts", float(n), {"thrusts_n": [1.0, 2.0, 3.0, float(n)]})
        n += 1
        _time.sleep(0.002)
    w.close()
    assert len(w.paths) >= 3 and all(p.exists() for p in w.paths)
    logs = [read_flight_log(p) for p in w.paths]
    assert not any(lg.truncated for lg in logs)
    values = [v for lg in logs for v in lg["/thrusts"].array("thrusts_n")[:, 3]]
    assert values == [float(i) for i in range(n)]


def test_that_the_3d_trajectory_plot_gives_a_metre_the_same_length_on_every_axis(tmp_path):
    """A flight along x with millimetres of noise in y and z must not fill the plot in y and z."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from groundstation.commands.logplot import equal_axes_3d

    t = np.linspace(0.0, 1.0, 200)
    pos = np.column_stack([3.0 * t, 0.002 * np.sin(40 * t), 1.0 + 0.001 * np.cos(30 * t)])
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    ax.plot(pos[:, 0], pos[:, 1], pos[:, 2])
    assert equal_axes_3d(ax, pos) == pytest.approx(3.0)
    spans = [np.ptp(lim) for lim in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
    assert spans == pytest.approx([3.0, 3.0, 3.0])
    box = np.asarray(ax.get_box_aspect())
    assert box / box[0] == pytest.approx([1.0, 1.0, 1.0])
    # every point inside the cube
    for k, lim in enumerate((ax.get_xlim(), ax.get_ylim(), ax.get_zlim())):
        assert lim[0] <= pos[:, k].min() and pos[:, k].max() <= lim[1]
    plt.close(fig)

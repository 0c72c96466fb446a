"""Schemas, mission files and validation: pure functions, no network."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest

from groundstation.cli import main as gs_main
from onboard.errors import MissionRejected, ProtocolError
from onboard.interface import (
    BatteryState, CrossGap, Figure8, Geofence, Goto, Grasp, Hold, Land, Mission, MissionContext, Morph, Release,
    Takeoff, Telemetry, VehicleLimits, check_mission, decode, default_catalogue, encode,
    load_mission_file, validate_mission,
)
from onboard.interface.catalogue import shape_inertia

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "missions").glob("*.toml"))
AIRBORNE = MissionContext(pos_enu_m=(0.0, 0.0, 1.0), airborne=True)


def gap(width_m: float, **kw) -> CrossGap:
    return CrossGap((1.0, 0.0, 1.0), (1.0, 0.0, 0.0), width_m, 0.6, 1.0, **kw)


def test_that_every_paper_experiment_has_a_valid_example_mission():
    names = {p.stem for p in EXAMPLES}
    assert {"gap_horizontal", "hole_vertical", "grasp_transport"} <= names
    assert any("figure8" in n or "morph" in n for n in names)
    for path in EXAMPLES:
        mission = load_mission_file(path)
        reasons, est = check_mission(mission)
        assert reasons == [], f"{path.name}: {reasons}"
        assert 0 < est.battery_frac_used < 0.8


def test_that_validation_reports_every_reason_at_once():
    mission = Mission("many", [
        Takeoff(1.0), Morph(0.5), gap(0.30),
        Grasp((1.0, 0.0, 1.0), dimensions_m=(0.19, 0.12, 0.3), mass_kg=0.6,
              inertia_kg_m2=(0.01, 0.01, 0.01)),
        Goto((math.nan, 0.0, 1.0)), Goto((0.0, 5.5, 1.0)),
    ])
    reasons = validate_mission(mission)
    assert len(reasons) == 5, reasons
    joined = "\n".join(reasons)
    for needle in ("size_m 0.5", "narrower than S size", "exceeds the 0.371 kg",
                   "not a finite number: pos_enu_m[0]", "outside the geofence"):
        assert needle in joined


def test_that_the_gap_limit_is_s_size_plus_the_tracking_margin_at_the_slowest_crossing():
    lim = VehicleLimits()
    # S size with the yaw error, plus per side the fixed clearance and k sigma at the slowest speed
    edge = lim.gap_footprint_m(lim.size_min_m) + 2 * lim.gap_margin_per_side_m(lim.gap_min_speed_m_s)
    assert edge > lim.size_min_m + lim.gap_clearance_m   # the tracking error is counted
    assert validate_mission(Mission("ok", [gap(edge + 0.001)]), context=AIRBORNE) == []
    assert validate_mission(Mission("no", [gap(edge - 0.001)]), context=AIRBORNE)
    too_big = validate_mission(Mission("no", [gap(0.40, pass_size_m=0.38)]), context=AIRBORNE)
    assert any("does not fit" in r for r in too_big)


def test_that_a_crossing_that_cannot_clear_the_tracking_margin_is_rejected_naming_the_numbers():
    lim = VehicleLimits()
    reasons = validate_mission(Mission("no", [gap(0.30)]), context=AIRBORNE)
    assert len(reasons) == 1, reasons
    r = reasons[0]
    side = (0.30 - lim.gap_footprint_m(lim.size_min_m)) / 2
    need = lim.gap_margin_per_side_m(1.0)
    for number in ("0.3 m opening", "S size 0.284 m", f"leaves {side * 1000:.0f} mm per side",
                   "at 1 m/s", f"needs {lim.gap_clearance_m / 2 * 1000:.0f} mm",
                   f"{lim.gap_margin_k_sigma:g} sigma tracking {lim.gap_tracking_margin_m(1.0) * 1000:.0f} mm",
                   f"= {need * 1000:.0f} mm", "no speed >= 0.2 m/s"):
        assert number in r, (number, r)
    # A size that fits only slower is flown slower, not rejected.
    size = math.floor(lim.gap_max_pass_size_m(0.40, 1.5) * 1000) / 1000
    fast = CrossGap((1.0, 0.0, 1.0), (1.0, 0.0, 0.0), 0.40, 0.6, 2.5, pass_size_m=size)
    v_fit = lim.gap_max_speed_m_s(0.40, size)
    assert 1.5 <= v_fit < 1.6, v_fit
    assert validate_mission(Mission("slow", [fast]), context=MissionContext(
        pos_enu_m=(-2.0, 0.0, 1.0), airborne=True)) == []


def test_that_the_max_payload_keeps_thrust_to_weight_above_1_3():
    lim = VehicleLimits()
    assert lim.max_payload_kg == pytest.approx(25.97 / (1.3 * 9.81) - 1.665)
    assert 0.37 < lim.max_payload_kg < 0.372

    def grasp(mass):
        return Mission("g", [Grasp((1.0, 0.0, 1.0), dimensions_m=(0.19, 0.12, 0.3), mass_kg=mass,
                                   inertia_kg_m2=(1e-3, 1e-3, 1e-3))])

    assert validate_mission(grasp(0.37), context=AIRBORNE) == []
    assert validate_mission(grasp(0.38), context=AIRBORNE)


def test_that_grasp_takes_exactly_one_object_description():
    at = (1.0, 0.0, 1.0)
    ok = [Grasp(at, object_id="express_box"), Grasp(at, dimensions_m=(0.19, 0.12, 0.35)),
          Grasp(at, dimensions_m=(0.19, 0.12, 0.35), mass_kg=0.2, inertia_kg_m2=(1e-3,) * 3)]
    for g in ok:
        assert validate_mission(Mission("g", [g]), context=AIRBORNE) == [], g
    bad = [Grasp(at), Grasp(at, object_id="piano"),
           Grasp(at, dimensions_m=(0.19, 0.12, 0.35), mass_kg=0.2),
           Grasp(at, object_id="express_box", mass_kg=0.2, inertia_kg_m2=(1e-3,) * 3),
           Grasp(at, dimensions_m=(0.30, 0.12, 0.35))]  # too wide for the ring at L size
    for g in bad:
        assert validate_mission(Mission("g", [g]), context=AIRBORNE), g


def test_that_a_mission_longer_than_the_battery_is_rejected():
    long = Mission("long", [Takeoff(1.0), Figure8(1.0, loops=40, centre_enu_m=(0, 0, 1))])
    reasons = validate_mission(long)
    assert any("battery" in r for r in reasons), reasons
    short = Mission("short", [Takeoff(1.0), Hold(10.0), Land()])
    assert validate_mission(short) == []
    assert any("battery" in r for r in
               validate_mission(short, context=MissionContext(battery_frac=0.25)))


@pytest.mark.parametrize("payload_kg", [0.0, 0.2])
@pytest.mark.parametrize("size_m", [0.414, 0.35, 0.284])
def test_that_the_mission_checks_hover_endurance_agrees_with_the_simulated_battery(size_m, payload_kg):
    """The validator's endurance model (linear in size, power ~ mass^1.5) against the sim's own
    battery, drained in hover at that size and payload. Deterministic; the worst of the six cases
    is 0.49 % (0.35 m with the 0.2 kg box): the bound is 2x that."""
    from sim.battery import hover_endurance_s

    simulated_s = hover_endurance_s(size_m, payload_kg=payload_kg)
    assert VehicleLimits().hover_endurance_s(size_m, payload_kg=payload_kg) == pytest.approx(simulated_s, rel=0.01)


def test_that_the_geofence_and_step_order_are_checked():
    fence = Geofence((-1.0, -1.0, 0.0), (1.0, 1.0, 2.0))
    reasons = validate_mission(
        Mission("f", [Goto((0.5, 0.0, 1.0)), Takeoff(1.0), Goto((3.0, 0.0, 1.0)), Release((0, 0, 1)),
                      Land(), Land()]), geofence=fence)
    joined = "\n".join(reasons)
    assert "step 0 (goto): the vehicle is on the ground" in joined
    assert "step 2 (goto): pos_enu_m (3, 0, 1) is outside the geofence" in joined
    assert "step 3 (release): nothing to release" in joined
    assert "step 5 (land): the vehicle is on the ground" in joined


def test_that_catalogue_objects_have_shape_inertias():
    cat = default_catalogue()
    assert {"express_box", "cylinder", "bar", "ellipsoid"} <= set(cat)
    box = cat["express_box"]
    assert box.dimensions_m == (0.19, 0.12, 0.35)
    m = box.mass_kg
    assert box.inertia_kg_m2 == pytest.approx(
        (m / 12 * (0.12**2 + 0.35**2), m / 12 * (0.19**2 + 0.35**2), m / 12 * (0.19**2 + 0.12**2)))
    jx, jy, jz = shape_inertia("cylinder", (0.2, 0.2, 0.4), 1.0)
    assert jz == pytest.approx(0.5 * 0.1**2) and jx == jy == pytest.approx((3 * 0.01 + 0.16) / 12)
    assert shape_inertia("ellipsoid", (0.2, 0.2, 0.2), 1.0) == pytest.approx((0.004,) * 3)


def test_that_messages_round_trip_and_foreign_versions_are_refused():
    t = Telemetry(vehicle_id="v1", t_s=1.5, size_m=0.3, thrusts_n=(4.0, 4.1, 4.2, 4.3),
                  battery=BatteryState(24.1, 0.8))
    assert decode(encode(t), Telemetry) == t
    newer = msgspec.msgpack.encode({**msgspec.to_builtins(t), "schema_version": 2})
    with pytest.raises(ProtocolError, match="unsupported schema_version 2"):
        decode(newer, Telemetry)
    extra = msgspec.msgpack.encode({**msgspec.to_builtins(Mission("m", [Land()])), "colour": 1})
    with pytest.raises(ProtocolError, match="unknown field `colour`"):
        decode(extra, Mission)
    with pytest.raises(ProtocolError):
        decode(b"\xc1\xff not msgpack", Mission)


def test_that_a_malformed_mission_file_names_the_problem(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text('schema_version = 1\nmission_id = "x"\n[[steps]]\ntype = "goto"\npos_enu_m = [1, 2]\n')
    with pytest.raises(MissionRejected, match=r"length 3.*steps\[0\].pos_enu_m"):
        load_mission_file(f)


def test_that_mission_check_exit_codes_follow_the_file(tmp_path, capsys):
    for path in EXAMPLES:
        assert gs_main(["mission", "check", str(path)]) == 0
    bad = tmp_path / "bad.toml"
    bad.write_text('schema_version = 1\nmission_id = "b"\n[[steps]]\ntype = "morph"\nsize_m = 0.2\n'
                   '[[steps]]\ntype = "takeoff"\naltitude_m = nan\n')
    assert gs_main(["mission", "check", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "size_m 0.2 m is outside" in out and "altitude_m = nan" in out
    (tmp_path / "syntax.toml").write_text("schema_version = = 1\n")
    assert gs_main(["mission", "check", str(tmp_path / "syntax.toml")]) == 2
    assert gs_main(["mission", "check", str(tmp_path / "missing.toml")]) == 2
    cfg = tmp_path / "site.toml"
    cfg.write_text("schema_version = 1\n[geofence]\nmin_enu_m = [-1, -1, 0]\nmax_enu_m = [1, 1, 2]\n")
    assert gs_main(["mission", "check", str(EXAMPLES[0]), "--config", str(cfg)]) == 1


def test_that_importing_the_ground_station_does_not_load_casadi():
    code = (
        "import sys, importlib\n"
        "import onboard.interface\n"
        "assert not {'casadi', 'numpy', 'zenoh'} & set(sys.modules), 'interface too heavy'\n"
        "import groundstation.cli\n"
        "from onboard.clitools import verbs\n"
        "for verb in verbs(groundstation.cli.COMMANDS):\n"
        "    verb.load()\n"
        "import groundstation.follow, groundstation.ui\n"
        "from groundstation.commands.logplot import run\n"
        "import onboard.service.flightlog\n"
        "assert 'casadi' not in sys.modules, 'casadi imported'\n"
        "print('ok')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "ok" in res.stdout, res.stderr


def test_that_every_cli_verb_has_one_entry_format_and_its_own_functions():
    import inspect

    import groundstation.cli
    import onboard.cli
    import sim.cli
    from onboard.clitools import Verb, verbs

    seen = set()
    for table in (onboard.cli.COMMANDS, sim.cli.COMMANDS, groundstation.cli.COMMANDS):
        for verb in verbs(table):
            add_arguments, run = verb.load()   # "module:function|help", both functions exist
            assert verb.help and inspect.signature(run).parameters.keys() == {"args"}, verb
            # one function per verb; a second name for the same verb says so ("alias of table3")
            assert (verb.module, verb.function) not in seen or verb.help.startswith("alias of "), \
                f"{verb.name}: a function serves two verbs"
            seen.add((verb.module, verb.function))
    with pytest.raises(ValueError, match="is not 'package.module:function|help'"):
        Verb.parse("old", "groundstation.commands.fleet|list the vehicles")


def test_that_mission_check_with_the_vehicle_config_uses_the_vehicle_geofence_and_limits(tmp_path, capsys):
    from onboard.service.config import load_service_config, mission_limits

    mission = tmp_path / "far.toml"
    mission.write_text('schema_version = 1\nmission_id = "far"\n[[steps]]\ntype = "takeoff"\naltitude_m = 1.0\n'
                       '[[steps]]\ntype = "goto"\npos_enu_m = [3.0, 0.0, 1.0]\nspeed_m_s = 1.0\n'
                       '[[steps]]\ntype = "land"\n')
    example = (ROOT / "config" / "onboard.example.toml").read_text()
    assert gs_main(["mission", "check", str(mission), "--config", str(ROOT / "config" / "onboard.example.toml")]) == 0
    vehicle = tmp_path / "onboard.toml"
    vehicle.write_text(example.replace("max_enu_m = [5.0, 5.0, 3.0]", "max_enu_m = [2.0, 2.0, 3.0]")
                       + "\n[limits]\nmax_speed_m_s = 0.5\n")
    capsys.readouterr()
    assert gs_main(["mission", "check", str(mission), "--config", str(vehicle)]) == 1
    out = capsys.readouterr().out
    assert "geofence" in out and "0.5" in out, out
    # the same limits object the vehicle's executor validates against
    limits, fence = mission_limits(load_service_config(vehicle))
    assert fence.max_enu_m == (2.0, 2.0, 3.0) and limits.max_speed_m_s == 0.5
    # the old [mission] keys would be silently ignored by a reader of [geofence]: refused instead
    old = tmp_path / "old.toml"
    old.write_text("schema_version = 1\n[mission]\ngeofence_max_enu_m = [2.0, 2.0, 3.0]\n")
    assert gs_main(["mission", "check", str(mission), "--config", str(old)]) == 2
    assert "mission.geofence_max_enu_m has moved to [geofence] max_enu_m" in capsys.readouterr().err


def test_that_the_follower_ends_on_the_missions_terminal_event_and_times_out_otherwise():
    import queue

    from groundstation.follow import follow
    from onboard.errors import LinkTimeout
    from onboard.interface import Event, EventKind, MissionReply

    mission = Mission("m1", [Takeoff(1.0), Land()])
    reply = MissionReply(True, "m1", [], "rr1")
    inbox: queue.Queue = queue.Queue()
    for kind, mid in ((EventKind.MISSION_COMPLETED, "other"), (EventKind.STEP_DONE, "m1"),
                      (EventKind.MISSION_FAILED, "m1"), (EventKind.MISSION_COMPLETED, "m1")):
        inbox.put(Event("rr1", kind, 1.0, "wall", mid))
    seen = []
    outcome = follow(inbox.get, mission, reply, 5.0, on_event=seen.append)
    assert outcome.kind is EventKind.MISSION_FAILED and outcome.message == "wall"
    assert [e.kind for e in seen] == [EventKind.STEP_DONE, EventKind.MISSION_FAILED]
    with pytest.raises(LinkTimeout, match="did not end within 0.3 s"):
        follow(queue.Queue().get, mission, reply, 0.3)


def test_that_the_follower_waits_for_the_reason_when_telemetry_shows_the_end_first():
    import queue
    import threading
    import time

    from groundstation.follow import EVENT_GRACE_S, follow
    from onboard.interface import Event, EventKind, MissionReply
    from onboard.interface.schemas import MissionState, MissionStatus, Telemetry

    mission = Mission("m1", [Takeoff(1.0), Land()])
    reply = MissionReply(True, "m1", [], "rr1")
    failed = Telemetry("rr1", 1.0, mission=MissionStatus("m1", MissionState.FAILED, 1, "goto", 0.5))
    inbox: queue.Queue = queue.Queue()
    inbox.put(failed)                       # the end in telemetry, its event 0.2 s later
    threading.Timer(0.2, lambda: inbox.put(Event("rr1", EventKind.MISSION_FAILED, 1.2, "crashed: wall", "m1"))).start()
    outcome = follow(inbox.get, mission, reply, 5.0)
    assert outcome.kind is EventKind.MISSION_FAILED and outcome.message == "crashed: wall"
    inbox = queue.Queue()
    inbox.put(failed)                       # the event lost: the telemetry ends it after the grace
    t0 = time.monotonic()
    outcome = follow(inbox.get, mission, reply, 5.0)
    assert outcome.kind is EventKind.MISSION_FAILED and outcome.message == ""
    assert EVENT_GRACE_S - 0.1 < time.monotonic() - t0 < EVENT_GRACE_S + 0.6

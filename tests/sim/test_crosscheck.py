"""`ringrotor-sim bench crosscheck`: the realistic plant agrees with RotorPy, an independent physics.

Goal (issue 10): within 2 cm and 2° after 5 s. Measured: open loop 0.07 mm / 0.001° with the
rotor's blow-back moment in both (5.7 mm / 0.12° without it), closed loop < 0.1 mm / 0.001°
(docs/sim.md). The bound here is 15 mm / 0.3°: open loop the vehicle is
unstable (the rotor drag acts at the prop discs, 47 mm under the COG, and tilts the vehicle
further into a lateral velocity), so integration differences grow with it; they stay below the
bound with a 2.5x margin, while a wrench term modelled differently does not: doubling RotorPy's
rotor drag coefficient moves the open-loop end point by far more (checked below). (With the
drag's lever at the motor mounts, 27 mm, the open-loop difference was 1.0 mm / 0.012° and the
bound 5 mm / 0.1°.)
"""
from __future__ import annotations

import pytest

pytest.importorskip("rotorpy")

from sim.bench import crosscheck as cc  # noqa: E402

BOUND_POS_M = 0.015
BOUND_ATT_DEG = 0.3


@pytest.fixture(scope="module")
def result():
    return {r["case"]: r for r in cc.crosscheck()["rows"]}


def test_that_the_realistic_plant_agrees_with_rotorpy_open_and_closed_loop(result):
    for case in ("open_loop", "closed_loop"):
        r = result[case]
        assert r["pos_diff_end_m"] < BOUND_POS_M, r
        assert r["att_diff_end_deg"] < BOUND_ATT_DEG, r
        assert r["goal_met"]
    # not the trivial agreement of a vehicle at rest: it flies 2.5 m, over 1.5 m/s, tilts > 15°
    ol = result["open_loop"]
    assert ol["travel_m"] > 2.0 and ol["max_speed_m_s"] > 1.5 and ol["max_tilt_deg"] > 15


def test_that_a_different_rotor_drag_in_rotorpy_breaks_the_agreement(monkeypatch, result):
    original = cc.rotorpy_params

    def doubled(plant):
        p = original(plant)
        p["k_d"] *= 2.0
        return p

    monkeypatch.setattr(cc, "rotorpy_params", doubled)
    _, commands = cc.closed_loop()
    r = cc.open_loop(commands)
    assert r["pos_diff_end_m"] > 10 * BOUND_POS_M


def test_that_rotorpy_with_the_opposite_flapping_sign_breaks_the_agreement(monkeypatch, result):
    """The blow-back moment is the same -k_flap Ω (v × e_z) in both, with k_flap < 0 (pitching
    away from the airspeed): RotorPy with the sign flipped (into the airspeed) must disagree."""
    original = cc.rotorpy_params

    def flipped(plant):
        p = original(plant)
        assert p["k_flap"] < 0
        p["k_flap"] = -p["k_flap"]
        return p

    monkeypatch.setattr(cc, "rotorpy_params", flipped)
    _, commands = cc.closed_loop()
    r = cc.open_loop(commands)
    assert r["pos_diff_end_m"] > 10 * BOUND_POS_M

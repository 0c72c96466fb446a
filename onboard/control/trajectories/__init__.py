"""Reference trajectories: minimum-snap polynomials, the 8-figure, mission segments, size
(morph) profiles, and differential flatness → :class:`~onboard.control.base.ReferenceWindow`.

The contract is in :mod:`.template` (``Trajectory.sample(t_s) -> FlatOutputs``, ``duration_s``).
"""
from onboard.control.trajectories.figure8 import Figure8
from onboard.control.trajectories.flatness import FlatState, flat_state, rotor_thrusts
from onboard.control.trajectories.minsnap import MinSnapTrajectory
from onboard.control.trajectories.reference import ReferenceBuilder
from onboard.control.trajectories.segments import Goto, Hold, Sequence, land, takeoff
from onboard.control.trajectories.size_profiles import (
    SIZE_L_M,
    SIZE_S_M,
    ConstantSize,
    FastMorph,
    PeriodicMorph,
    SizeProfile,
    SizeRamp,
)
from onboard.control.trajectories.template import FlatOutputs, Trajectory

__all__ = [
    "SIZE_L_M", "SIZE_S_M", "ConstantSize", "FastMorph", "Figure8", "FlatOutputs", "FlatState",
    "Goto", "Hold", "MinSnapTrajectory", "PeriodicMorph", "ReferenceBuilder", "Sequence",
    "SizeProfile", "SizeRamp", "Trajectory", "flat_state", "land", "rotor_thrusts", "takeoff",
]

"""Mission step programs, one registry keyed by the step's type (onboard.interface.schemas).

A program is ``program(ctx, step)``: a generator that yields Segments and returns the STEP_DONE
event's data (onboard/missions/context.py). Register one with ``@program(StepType)``; the
executor looks it up with :func:`program_for`. Modules: ``motion`` (take-off, land, hold, goto,
abort, morph, trajectory, figure-8), ``gap`` (cross_gap), ``grasp`` (grasp with its contact
detection), ``release``.
"""
from __future__ import annotations

from collections.abc import Callable, Generator

from onboard.missions.context import ProgramContext, Segment

Program = Callable[[ProgramContext, object], Generator[Segment, None, dict]]
PROGRAMS: dict[type, Program] = {}


def program(step_type: type) -> Callable[[Program], Program]:
    """Register the decorated function as the program of ``step_type`` (one per type)."""
    def register(fn: Program) -> Program:
        if step_type in PROGRAMS:
            raise ValueError(f"a program for {step_type.__name__} is already registered")
        PROGRAMS[step_type] = fn
        return fn
    return register


def program_for(step) -> Program:
    try:
        return PROGRAMS[type(step)]
    except KeyError:
        raise KeyError(f"no program for the step type {type(step).__name__}") from None


from onboard.missions.programs import gap, grasp, motion, release  # noqa: E402,F401 - they register

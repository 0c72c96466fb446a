"""CPU affinity and scheduling of the onboard service, from ``[service]``, where the system permits.

``cpu_affinity`` (a list of CPU numbers) goes to ``os.sched_setaffinity``; ``sched_policy``
("other", "batch", "idle", "fifo", "rr") with ``sched_priority`` (1-99 for fifo/rr) to
``os.sched_setscheduler``. Real-time policies need CAP_SYS_NICE or an RLIMIT_RTPRIO (the systemd
unit, deploy/ringrotor-onboard.service, sets CPUAffinity, CPUSchedulingPolicy and LimitRTPRIO).
Nothing here raises: :func:`apply_process_settings` reports what was asked, what the process got
and why anything was refused, so the service logs it and ``check`` shows it.
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

POLICIES = {"other": "SCHED_OTHER", "batch": "SCHED_BATCH", "idle": "SCHED_IDLE", "fifo": "SCHED_FIFO",
            "rr": "SCHED_RR"}


@dataclass
class ProcessSettings:
    """What was asked and what the process runs with now."""

    asked_affinity: list[int] | None
    asked_policy: str
    asked_priority: int
    affinity: list[int] = field(default_factory=list)
    policy: str = "other"
    priority: int = 0
    refused: list[str] = field(default_factory=list)

    @property
    def granted(self) -> bool:
        return not self.refused

    def summary(self) -> str:
        got = f"CPUs {','.join(map(str, self.affinity)) or '?'}, {self.policy}"
        if self.policy in ("fifo", "rr"):
            got += f" priority {self.priority}"
        return got + ("" if self.granted else f" (refused: {'; '.join(self.refused)})")

    def to_dict(self) -> dict:
        return {"asked": {"cpu_affinity": self.asked_affinity, "sched_policy": self.asked_policy,
                          "sched_priority": self.asked_priority},
                "cpu_affinity": self.affinity, "sched_policy": self.policy, "sched_priority": self.priority,
                "refused": list(self.refused)}


def current_settings() -> tuple[list[int], str, int]:
    """(CPUs, policy name, priority) of this process."""
    affinity = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    policy, priority = "other", 0
    if hasattr(os, "sched_getscheduler"):
        value = os.sched_getscheduler(0)
        policy = next((k for k, name in POLICIES.items() if getattr(os, name, None) == value), str(value))
        priority = os.sched_getparam(0).sched_priority
    return affinity, policy, priority


def apply_process_settings(cpu_affinity, sched_policy: str = "other", sched_priority: int = 0) -> ProcessSettings:
    """Apply what the system permits; never raises. ``cpu_affinity`` None leaves it alone."""
    res = ProcessSettings(list(cpu_affinity) if cpu_affinity is not None else None, sched_policy, int(sched_priority))
    if cpu_affinity is not None:
        try:
            os.sched_setaffinity(0, set(cpu_affinity))
        except (OSError, ValueError, AttributeError) as exc:
            res.refused.append(f"cpu_affinity {list(cpu_affinity)}: {exc}")
    if sched_policy != "other" or sched_priority:
        try:
            policy = getattr(os, POLICIES[sched_policy])
            os.sched_setscheduler(0, policy, os.sched_param(sched_priority))
        except (OSError, ValueError, AttributeError, KeyError) as exc:
            res.refused.append(f"sched_policy {sched_policy} priority {sched_priority}: {exc}")
    res.affinity, res.policy, res.priority = current_settings()
    return res


# A loop thread (the service's control loop) raises itself this far above
# the other threads of its process when the process runs SCHED_RR/FIFO. At one priority the
# threads of a process do not preempt each other: a loop woken while another thread computes
# waits until that one blocks (or its round-robin slice of 100 ms ends), and under the GIL even
# its request for the lock waits for that.
LOOP_PRIORITY_BOOST = 5


def boost_this_thread(delta: int = LOOP_PRIORITY_BOOST) -> tuple[int, int] | None:
    """Raise the calling thread's real-time priority by ``delta`` (capped at the maximum) when
    it runs SCHED_RR or SCHED_FIFO. Returns (priority before, after), or None (not real-time, or
    refused). Threads the caller makes later inherit the raised priority: lower them with
    :func:`set_this_thread_priority`."""
    if not hasattr(os, "sched_getscheduler"):
        return None
    policy = os.sched_getscheduler(0)
    if policy not in (os.SCHED_RR, os.SCHED_FIFO):
        return None
    before = os.sched_getparam(0).sched_priority
    after = min(os.sched_get_priority_max(policy), before + delta)
    try:
        os.sched_setscheduler(0, policy, os.sched_param(after))
    except OSError as exc:
        log.warning("thread priority %d -> %d refused: %s", before, after, exc)
        return None
    return before, after


def set_this_thread_priority(priority: int) -> None:
    """The calling thread's real-time priority (its policy kept); nothing when not real-time."""
    if not hasattr(os, "sched_getscheduler") or os.sched_getscheduler(0) not in (os.SCHED_RR, os.SCHED_FIFO):
        return
    try:
        os.sched_setscheduler(0, os.sched_getscheduler(0), os.sched_param(priority))
    except OSError as exc:
        log.warning("thread priority %d refused: %s", priority, exc)

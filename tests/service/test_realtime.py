"""[service] CPU affinity and scheduling (onboard/service/realtime.py): what is granted is
reported, a refusal is reported with its reason and never raises; bad values are config errors."""
from __future__ import annotations

import os
import threading

import pytest

from onboard.errors import ConfigError
from onboard.service.config import service_config_from_dict
from onboard.service.realtime import apply_process_settings


def _in_thread(fn):
    """Affinity and policy are per thread on Linux: try them on a thread of their own."""
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("r", fn()))
    th.start()
    th.join(5.0)
    return out["r"]


def test_that_an_affinity_the_system_permits_is_granted_and_reported():
    cpu = max(os.sched_getaffinity(0))
    got = _in_thread(lambda: apply_process_settings([cpu]))
    assert got.granted and got.affinity == [cpu]
    assert got.summary().startswith(f"CPUs {cpu}, ")
    assert got.to_dict()["asked"]["cpu_affinity"] == [cpu]


def test_that_a_refused_setting_is_reported_with_its_reason_and_does_not_raise():
    got = _in_thread(lambda: apply_process_settings([4096]))
    assert not got.granted and "cpu_affinity [4096]" in got.refused[0]
    assert got.affinity == sorted(os.sched_getaffinity(0))        # unchanged, and said so
    assert "refused" in got.summary()


def test_that_a_priority_without_a_real_time_policy_is_a_config_error():
    with pytest.raises(ConfigError, match="sched_priority"):
        service_config_from_dict({"schema_version": 1, "service": {"sched_policy": "other", "sched_priority": 10}})
    with pytest.raises(ConfigError, match="sched_priority"):
        service_config_from_dict({"schema_version": 1, "service": {"sched_policy": "fifo"}})
    with pytest.raises(ConfigError, match="cpu_affinity"):
        service_config_from_dict({"schema_version": 1, "service": {"cpu_affinity": []}})
    cfg = service_config_from_dict({"schema_version": 1, "service": {"cpu_affinity": [0], "sched_policy": "rr",
                                                                     "sched_priority": 5}})
    assert cfg.service.cpu_affinity == [0] and cfg.service.sched_policy == "rr"

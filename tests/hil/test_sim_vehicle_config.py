"""Sim vehicle configuration: the example file loads; errors name the field."""
from pathlib import Path

import pytest

from onboard.errors import ConfigError
from sim.autopilot.config import config_from_dict, load_config, parse_target

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "sim_vehicle.toml"


def test_that_the_example_config_loads_into_typed_objects():
    cfg = load_config(EXAMPLE)
    assert cfg.mavlink.onboard_target.endswith(":14540")
    assert cfg.mavlink.onboard_streams["ODOMETRY"] == 30   # PX4's companion-link default; the service asks 100 Hz


@pytest.mark.parametrize("raw, field", [
    ({"offboard": {"loss_timeout_s": -1}}, "offboard.loss_timeout_s"),
    ({"signing": {"enabled": True, "key_hex": "00"}}, "signing"),
    ({"mavlink": {"onboard_streams": {"NOPE": 1.0}}}, "NOPE"),
    ({"faults": [{"kind": "motor_loss", "start_s": 1.0}]}, "thrust_lost_fraction"),
    ({"sim": {"typo_field": 1}}, "typo_field"),
])
def test_that_a_bad_config_raises_a_config_error_naming_the_field(raw, field):
    with pytest.raises(ConfigError, match=field):
        config_from_dict({"schema_version": 1, **raw})


def test_that_an_unknown_schema_version_is_refused():
    with pytest.raises(ConfigError, match="schema_version"):
        config_from_dict({"schema_version": 99})


def test_that_targets_accept_the_pymavlink_style_prefixes():
    assert parse_target("udp:127.0.0.1:14540") == ("127.0.0.1", 14540)
    assert parse_target("udpout:10.0.0.2:14550") == ("10.0.0.2", 14550)
    with pytest.raises(ValueError):
        parse_target("127.0.0.1")

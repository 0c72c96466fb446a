"""Zenoh plumbing: session config, the vehicle endpoint, the ground-station client, a router."""
from onboard.comms.config import (
    AccessConfig, TlsConfig, ZenohConfig, free_tcp_port, loopback_config, open_session,
    zenoh_config_from_table,
)
from onboard.comms.station import Fleet, GroundStation, NotDelivered, Presence, VehiclePresence
from onboard.comms.vehicle import GsLink, GsStatus, VehicleEndpoint

__all__ = ["AccessConfig", "TlsConfig", "ZenohConfig", "free_tcp_port", "loopback_config",
           "open_session", "zenoh_config_from_table", "Fleet", "GroundStation", "NotDelivered",
           "Presence", "VehiclePresence", "GsLink", "GsStatus", "VehicleEndpoint"]

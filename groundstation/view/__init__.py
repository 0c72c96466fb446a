"""``ringrotor-gs view``: the flight in Foxglove, live (WebSocket relay of the fleet's Zenoh
telemetry) or from a flight log; the scene and layout helpers (docs/flightlog.md)."""

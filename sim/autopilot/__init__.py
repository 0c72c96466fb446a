"""PX4-like autopilot for the simulated vehicle, spoken to over MAVLink 2 on UDP.

- :mod:`.config`    typed, validated TOML configuration of the whole simulated vehicle
- :mod:`.control`   the autopilot's own controllers (position → attitude → body rate → thrusts)
- :mod:`.autopilot` flight logic: arming, modes, offboard rules and failsafes (no MAVLink here)
- :mod:`.estimate`  motion-capture-like state estimate (noise, latency)
- :mod:`.faults`    timed fault injection
- :mod:`.endpoint`  one UDP MAVLink endpoint: signing policy, counters, injected link faults
- :mod:`.server`    MAVLink protocol: commands/ACKs, setpoints, telemetry streams
"""

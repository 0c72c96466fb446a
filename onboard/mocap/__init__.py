"""Motion capture on the onboard computer: a rigid body read from a mocap system through a
maintained client library, checked (dropouts, frozen frames, jumps), and forwarded to the
autopilot as MAVLink ODOMETRY (external vision).

- :mod:`onboard.mocap.config`: the typed ``[mocap]`` section.
- :mod:`onboard.mocap.source`: the small interface every system implements (:class:`MocapSource`).
- :mod:`onboard.mocap.qualisys`: Qualisys QTM through ``qtm-rt`` (pure Python).
- :mod:`onboard.mocap.monitor`: frame quality checks and counters.
- :mod:`onboard.mocap.forward`: ODOMETRY at the mocap rate, timestamps in the autopilot's clock.
"""

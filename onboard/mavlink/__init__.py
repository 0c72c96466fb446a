"""Typed MAVLink link from the onboard computer to the autopilot (pymavlink).

Layering: pymavlink bytes/messages (here only) → :mod:`onboard.mavlink.link` typed link
→ the service's control loop. PX4 mode numbers live in :mod:`onboard.mavlink.px4`, shared
with the simulated autopilot.
"""

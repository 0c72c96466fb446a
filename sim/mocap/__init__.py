"""The simulated motion-capture system: the truth pose served over the Qualisys RT protocol
(:mod:`sim.mocap.qtm_server`), and the simulated autopilot's external-vision fusion
(:mod:`sim.mocap.ev_fusion`)."""

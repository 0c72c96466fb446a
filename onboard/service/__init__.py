"""The onboard service: configuration, the 100 Hz control loop, flight log."""

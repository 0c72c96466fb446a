"""Controllers (NMPC, PID, LQR), trajectories and the shared controller contract."""

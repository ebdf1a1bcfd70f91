"""Flight-software guidance: reference trajectories and setpoint sources."""

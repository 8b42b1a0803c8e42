"""MAVLink links to PX4 vehicles: connections, per-vehicle state, commands, setpoint streams, frames."""

"""What the ground station and the simulator share, and nothing of either: the clock, frames, PX4 and MAVLink
protocol facts, the mission schema and the vehicle types."""

"""Rigs that compose the ground station and the simulator in one process (neither imports the other)."""

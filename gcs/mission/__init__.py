"""Live missions: the executor's state machine and the planned track the setpoint streams read."""

"""The vehicle model: dynamics, sliding-mode controller, RBF observers, wind, vehicle types.

No I/O and no MAVLink: the simulator, the data generator and the planner all import it.
Its numerical kernels are compiled by :mod:`gcs.core.jit`.
"""

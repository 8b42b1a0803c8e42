"""One mission flown, whatever flies it: the executor's state machine, what it asks of its vehicles (fleet), its
preflight and in-flight checks, its record and the snapshots it publishes, and the ways to fly it without real
vehicles."""

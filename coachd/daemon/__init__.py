"""Control daemon: fixed-rate loop, pacing, roll-out state machine, executor, service main."""

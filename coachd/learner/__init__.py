"""The learner process: COACH, Policy Search and the hybrid over the bus, checkpointed."""

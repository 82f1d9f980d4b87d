"""Teacher-guided sampling on the simulator (privileged): config, trial environments, the planner policy."""

"""PPO with the report's guards and the trainer: rollouts, checkpoints, exact resume (report section 9)."""

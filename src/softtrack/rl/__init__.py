"""PPO for the residual learner (report section 9)."""

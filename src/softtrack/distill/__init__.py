"""Distillation: the privileged planner's corrections taught to the bounded residual (DAgger)."""

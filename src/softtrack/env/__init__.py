"""The training environment (report sections 6-8): reference tables, typed step state, observation
groups, the reward profile and terms, terminations, tracking errors (docs/architecture.md)."""

"""Evaluation (report sections 10.3 and 11): the evaluation loop, its policies, metrics and `evaluate`."""

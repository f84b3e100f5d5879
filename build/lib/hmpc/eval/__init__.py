"""Evaluation: the rollout path, held-out metrics, decision regret and the demo."""

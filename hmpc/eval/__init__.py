"""Evaluation: the rollout path, held-out metrics, decision regret, closed-loop model selection,
pictures of a trial and the demo."""

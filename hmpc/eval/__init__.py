"""Evaluation: held-out metrics, decision regret, Table I (the demo is a short one) and its wandb
sweeps, closed-loop model selection and pictures of a trial (the rollout path: hmpc.runtime)."""

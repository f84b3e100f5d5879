"""The MPC core: cost J, candidates, the model env F o G, planners, policies, safety, baselines."""

"""Reinforcement learning against the adaptive controller: PPO training on the gymnasium
environments of :mod:`hyperno.envs` and the paper's comparison (stable-baselines3 and torch are
imported only by the functions that need them)."""

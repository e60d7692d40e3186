"""Learned policies: Stable-Baselines3 adapters, training-time wrappers and the SB3 policy."""

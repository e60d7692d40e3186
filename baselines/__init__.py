"""Planners and estimators: VO-MPC, safety shield, deterministic MPC, ORCA, goal tracking."""

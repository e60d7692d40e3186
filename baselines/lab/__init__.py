"""The experiment layer: the ``vo-env`` command and its sub-commands (:mod:`baselines.lab.cli`).

It sits above the planners (:mod:`baselines`) and the learned policies (:mod:`agents`) and may
import both; nothing outside ``baselines.lab`` imports it.
"""

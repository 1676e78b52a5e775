"""Stable-Baselines3 agents on CMGSlew-v0, trained and measured against the
classical controllers of ``baselines``. Training needs the ``train`` extra; loading and
running trained agents (``training.agents``, ``training.inference``) needs neither torch
nor SB3."""

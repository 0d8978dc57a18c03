"""Policies and training glue for rsl-rl-lib 5.5.1 (models, configs, checkpoints)."""

"""Evaluation scripts that measure trained policies and print figures."""

"""Evaluation harness: episodes, metrics, runner, report."""

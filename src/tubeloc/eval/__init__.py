"""Evaluation: metrics, plots, reports and the evaluation harness."""

"""Evaluation: metrics, floors, baselines, tables, plots and the evaluation of a run."""

"""Layer 5, evaluation: metrics, floors, baselines, tables, plots and the evaluation of a run."""

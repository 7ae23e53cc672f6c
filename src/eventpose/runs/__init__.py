"""The run contract: checkpoints and the run folder."""

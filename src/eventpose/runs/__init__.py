"""Layer 4, the run contract: checkpoints and the run folder."""

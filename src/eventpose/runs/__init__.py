"""The run contract: its records (checkpoint, sequence entry, results), checkpoints and the run folder."""

"""Training: the loop, its losses, its batches and its processes."""

"""Layer 5, training: the loop, its losses, its batches and its processes."""

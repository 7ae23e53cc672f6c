"""Layer 7, whole workflows: the demo and the paper's protocol."""

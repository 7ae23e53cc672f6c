"""Whole workflows: the demo and the paper's protocol."""

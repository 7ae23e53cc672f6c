"""The pipeline from a sequence to training samples: windows, representations, augmentations, splits, datasets, shards."""

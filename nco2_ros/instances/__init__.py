"""Problem instances: TSPLIB files, generated families, evaluation datasets."""

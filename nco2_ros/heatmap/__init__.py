"""The paper's heatmap walk: batches, the network, active search and training."""

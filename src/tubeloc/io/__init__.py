"""Frame sources, metadata, ground truth and dataset manifests."""

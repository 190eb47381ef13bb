"""Synthetic street routes and the speed-profile resampler for real traversals."""

"""Data: audio features, motion vectors, the SAM layout, the feature cache and the data module."""

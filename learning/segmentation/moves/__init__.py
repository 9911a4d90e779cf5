"""The sampler's moves (docs/segmentation.md, mathematics section 3). Each returns (accepted, proposed) counts for
the traces."""

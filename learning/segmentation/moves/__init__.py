"""The sampler's moves (BPARHMM.md section 3). Each returns (accepted, proposed) counts for the traces."""

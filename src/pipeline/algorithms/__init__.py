"""The comparison methods, the episode runner and the MBRL loop (paper, Algorithm 1)."""

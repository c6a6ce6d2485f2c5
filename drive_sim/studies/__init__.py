"""Experiments over the simulator: the paper's sweeps and their report, the claims judged, the benchmark, solver comparisons, centroid checks, synthetic photos and observations."""

"""PPG, the planned path generator (S2P2 Section III-B): costmaps, planners, labels and metrics."""

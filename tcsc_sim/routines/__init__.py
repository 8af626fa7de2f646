"""Analysis routines that serve every plant: equilibrium and linearization, modes, critical
clearing time, trajectory metrics, round-off ensembles, latency statistics."""

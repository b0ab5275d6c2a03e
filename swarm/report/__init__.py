"""Turn a run's results into files: metrics.json, TUM trajectories, map CSVs, PNG plots."""

"""cslam sim: world model (vehicle, sensor), scenarios, dataset replay, world node."""

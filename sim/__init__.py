"""cslam sim: world model (vehicle, sensor), scenarios, MRCLAM loading, dataset replay and plan (no nodes)."""

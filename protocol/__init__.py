"""cslam protocol: wire messages, msgpack codec and key expressions (the only contract between processes)."""

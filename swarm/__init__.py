"""cslam swarm: FastSLAM 2.0 filter, map fusion (MP/TMP-CSLAM) and the robot node.

The pure core (``swarm.motion``, ``swarm.fastslam2``, ``swarm.fusion``,
``swarm.metrics``) imports only numpy/scipy; nodes and the CLI live in
``swarm.node`` and ``swarm.cli``.
"""

"""The swarm's processes: thin Zenoh plumbing around the robot core (docs/design.md sections 2-3).

``config`` (RobotConfig, WorldConfig, Pace, MapWire; light, read by the command line),
``events`` (typed events of the Zenoh callbacks), the robot (``robot`` and its parts
``link``, ``frames``, ``fusion``, ``inbox``, ``rejoin``, ``checkpoint``), the world
(``world``, ``world_queries``), ``router``, and ``cslam up`` (``launch``, ``upwatch``,
``upresult``, ``collect``); recording, replay and viewing (``recorder``, ``replay``,
``evaluate``, ``mcap_*``, ``viewer*``).
"""

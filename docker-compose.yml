# cslam swarm on one Docker network. Multicast scouting does not cross Docker
# networks, so every node has explicit endpoints: robots seed on the world and
# Zenoh gossip completes the full peer mesh (every node listens on :7447).
#
#   docker compose up --build                  # world + r1 + r2
#   cslam status --connect tcp/127.0.0.1:7447 --no-multicast-scouting   # from the host
#   docker compose --profile tools run --rm status
#   docker compose --profile router up         # also a zenohd router on host port 7448
name: cslam

x-cslam: &cslam
  build: .
  image: cslam:local
  init: true
  restart: "no"
  stop_grace_period: 5s

services:
  world:
    <<: *cslam
    hostname: world
    command: ["world", "--scenario", "paper-square", "--seed", "1", "--pace", "realtime",
              "--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "7447:7447"

  r1:
    <<: *cslam
    hostname: r1
    depends_on: [world]
    command: ["robot", "--id", "r1", "--scenario", "paper-square", "--seed", "1",
              "--connect", "tcp/world:7447", "--listen", "tcp/0.0.0.0:7447",
              "--no-multicast-scouting"]

  r2:
    <<: *cslam
    hostname: r2
    depends_on: [world]
    command: ["robot", "--id", "r2", "--scenario", "paper-square", "--seed", "1",
              "--connect", "tcp/world:7447", "--listen", "tcp/0.0.0.0:7447",
              "--no-multicast-scouting"]

  # One-shot status query from inside the network (client mode via the world).
  status:
    <<: *cslam
    profiles: [tools]
    depends_on: [world]
    command: ["status", "--connect", "tcp/world:7447", "--connect", "tcp/r1:7447",
              "--no-multicast-scouting"]

  # Optional Zenoh router (same 1.10.x line as the eclipse-zenoh wheel): peers route
  # for its clients, so tools outside can use it as a single stable entry point.
  router:
    image: eclipse/zenoh:1.10.2
    profiles: [router]
    hostname: router
    restart: "no"
    depends_on: [world, r1, r2]
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting",
              "--connect", "tcp/world:7447", "--connect", "tcp/r1:7447",
              "--connect", "tcp/r2:7447"]
    ports:
      - "7448:7447"

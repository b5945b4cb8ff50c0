# swarmtrack in containers: the ground station with its REST API, and one PX4-like emulator per
# UAV of scenarios/paper.toml (3 vehicles, MAVLink systems 1-3), flying in real time.
#
#   export SWARMTRACK_SIGNING_KEY=$(python3 -c "import secrets; print(secrets.token_hex(32))")
#   export SWARMTRACK_API_TOKEN=$(python3 -c "import secrets; print(secrets.token_urlsafe(32))")
#   docker compose up --build          # then http://localhost:8000/health, missions in ./missions
#   swarmtrack report missions         # figures and report.html of the finished mission
#
# Safe by default, like `swarmtrack run`: every MAVLink link is signed with the key in
# SWARMTRACK_SIGNING_KEY and the API needs SWARMTRACK_API_TOKEN, both from the environment
# (compose refuses to start without either; nothing secret is in a file or the image; the
# simulator's signing timestamps follow the wall clock), and every port is published on
# 127.0.0.1 only
# (SWARMTRACK_PUBLISH_HOST=0.0.0.0 to reach it from other hosts; the token then crosses the
# network as plain HTTP unless a TLS proxy sits in front).
#
# Network layout. One simulator service flies the three vehicles in one world with one clock
# (a synchronised start: vehicles in separate worlds, started a second apart, disagree on the
# time of every radar return). It binds its sockets on 0.0.0.0 inside the `swarm` network
# (--bind-host) and sends each link to the ground station by service name (--host gcs,
# resolved once at start), in the PX4 SITL port layout of vehicle_sim/ports.py (vehicle K:
# API to gcs:14540+K, listening on 14580+K; GCS link to 14550, listening on 18570+K;
# simulator truth to gcs:14520). The station listens on 0.0.0.0 and answers the address each
# vehicle sends from, so neither side needs the other's container address.
#
# Clock: real time (--speed 1), no lockstep. The world's clock starts when the simulator
# starts, which waits for the station to be healthy (its API answers /health: it is listening);
# MAVLink time fields carry simulated time. A mission is one `up`: the ground station ends
# after the scenario's duration, the simulator likewise.
# (no top-level `name:`: Debian's docker-compose 1.29 refuses it; the project is named after
# the directory, or COMPOSE_PROJECT_NAME)
x-swarmtrack: &swarmtrack
  build: .
  image: swarmtrack:0.1.0
  init: true

services:
  gcs:
    <<: *swarmtrack
    # listens on udpin://0.0.0.0:14540+K (vehicle K) and :14520 (simulator truth channel)
    command: ["swarmtrack", "gcs", "scenarios/paper.toml", "--mission-dir", "/missions", "--host", "0.0.0.0", "--base-port", "14540", "--discover-timeout", "60", "--api-port", "8000", "--api-host", "0.0.0.0"]
    networks: [swarm]
    environment:
      SWARMTRACK_API_TOKEN: ${SWARMTRACK_API_TOKEN:?set SWARMTRACK_API_TOKEN, the API's bearer token}
      SWARMTRACK_SIGNING_KEY: ${SWARMTRACK_SIGNING_KEY:?set SWARMTRACK_SIGNING_KEY, the MAVLink signing key}
    ports:
      - "${SWARMTRACK_PUBLISH_HOST:-127.0.0.1}:8000:8000/tcp"     # REST API
    volumes:
      - ./missions:/missions
    stop_signal: SIGINT
    stop_grace_period: 20s
    restart: "no"  # one mission per `up`
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://localhost:8000/health', timeout=4).status == 200 else 1)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 60s

  # Simulator healthcheck: every vehicle is streaming — `swarmtrack probe` sends a heartbeat to
  # each GCS link and waits for MAVLink from that system id (a live process with a stuck loop,
  # or a closed port, is unhealthy). The station's API links are left alone.
  sim:
    <<: *swarmtrack
    command: ["swarmtrack", "sim", "scenarios/paper.toml", "--host", "gcs", "--bind-host", "0.0.0.0", "--speed", "1"]
    networks: [swarm]
    ports:  # the vehicles' GCS links, for QGroundControl or MAVProxy on the host
      - "${SWARMTRACK_PUBLISH_HOST:-127.0.0.1}:18570:18570/udp"   # vehicle 0 (system 1)
      - "${SWARMTRACK_PUBLISH_HOST:-127.0.0.1}:18571:18571/udp"   # vehicle 1
      - "${SWARMTRACK_PUBLISH_HOST:-127.0.0.1}:18572:18572/udp"   # vehicle 2
    environment:
      SWARMTRACK_SIGNING_KEY: ${SWARMTRACK_SIGNING_KEY:?set SWARMTRACK_SIGNING_KEY, the MAVLink signing key}
    depends_on:
      gcs:
        condition: service_healthy
    restart: "no"  # a restarted simulator would start its world again at t = 0
    healthcheck:
      test: ["CMD", "swarmtrack", "probe", "127.0.0.1:18570", "127.0.0.1:18571", "127.0.0.1:18572", "--system", "1", "--system", "2", "--system", "3", "--timeout", "3"]
      interval: 10s
      timeout: 15s
      retries: 3
      start_period: 10s

networks:
  swarm:
    driver: bridge

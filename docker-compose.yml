# swarmtrack in containers: the ground station with its REST API, and one PX4-like emulator per
# UAV of scenarios/paper.toml (3 vehicles, MAVLink systems 1-3), flying in real time.
#
#   mkdir -p keys && python3 -c "import secrets; print(secrets.token_hex(32))" > keys/mavlink.key
#   export SWARMTRACK_API_TOKEN=$(python3 -c "import secrets; print(secrets.token_urlsafe(32))")
#   docker compose up --build          # then http://localhost:8000/health, missions in ./missions
#   swarmtrack report missions         # figures and report.html of the finished mission
#
# Safe by default, like `swarmtrack run`: every MAVLink link is signed with keys/mavlink.key
# (SWARMTRACK_KEY_DIR to use another directory; the emulators keep their signing timestamps
# beside the key, so the directory is writable), the API needs SWARMTRACK_API_TOKEN (compose
# refuses to start without it), and every port is published on 127.0.0.1 only
# (SWARMTRACK_PUBLISH_HOST=0.0.0.0 to reach it from other hosts; the token then crosses the
# network as plain HTTP unless a TLS proxy sits in front).
#
# Network layout. `swarmtrack sim --host H` both sends to H and binds its own sockets on H
# (vehicle_sim/ports.py), so an emulator cannot bind the ground station's address from a
# container of its own. The emulators therefore join the ground station's network namespace
# (network_mode: service:gcs): each one is still its own container and process, and the PX4
# SITL port layout of vehicle_sim/ports.py is unchanged (vehicle K: API 127.0.0.1:14540+K,
# listening on 14580+K; GCS link to 14550, listening on 18570+K). Only the simulator channel's
# listen port is per vehicle (14521+K), as the three processes share one port space.
# The ground station sits on the `swarm` network; ports are published from it.
#
# Clock: real time (--speed 1), no lockstep. Each emulator's simulated clock starts when its
# process starts; MAVLink time fields carry simulated time. A mission is one `up`: the ground
# station ends after the scenario's duration, the emulators likewise.
# (no top-level `name:`: Debian's docker-compose 1.29 refuses it; the project is named after
# the directory, or COMPOSE_PROJECT_NAME)
x-swarmtrack: &swarmtrack
  build: .
  image: swarmtrack:0.1.0
  init: true

x-signing-key: &signing-key
  - ${SWARMTRACK_KEY_DIR:-./keys}:/keys

x-emulator-health: &emulator-health
  interval: 10s
  timeout: 5s
  retries: 3
  start_period: 10s

services:
  gcs:
    <<: *swarmtrack
    # listens on udpin://127.0.0.1:14540+K (vehicle K) and :14520 (simulator truth channel)
    command: ["swarmtrack", "gcs", "scenarios/paper.toml", "--mission-dir", "/missions", "--host", "127.0.0.1", "--base-port", "14540", "--discover-timeout", "60", "--api-port", "8000", "--api-host", "0.0.0.0", "--signing-key", "/keys/mavlink.key"]
    networks: [swarm]
    environment:
      SWARMTRACK_API_TOKEN: ${SWARMTRACK_API_TOKEN:?set SWARMTRACK_API_TOKEN, the API's bearer token}
    ports:
      - "${SWARMTRACK_PUBLISH_HOST:-127.0.0.1}:8000:8000/tcp"     # REST API
      - "${SWARMTRACK_PUBLISH_HOST:-127.0.0.1}:18570:18570/udp"   # vehicle 0's GCS link (QGC)
      - "${SWARMTRACK_PUBLISH_HOST:-127.0.0.1}:18571:18571/udp"   # vehicle 1
      - "${SWARMTRACK_PUBLISH_HOST:-127.0.0.1}:18572:18572/udp"   # vehicle 2
    volumes:
      - ./missions:/missions
      - ${SWARMTRACK_KEY_DIR:-./keys}:/keys
    stop_signal: SIGINT
    stop_grace_period: 20s
    # one mission per `up`: a restarted gcs container gets a new network namespace, which the
    # emulators (network_mode: service:gcs) would not follow
    restart: "no"
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://localhost:8000/health', timeout=4).status == 200 else 1)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 60s

  # Emulator healthcheck: the vehicle is streaming — `swarmtrack probe` sends a heartbeat to
  # its GCS link and waits for MAVLink from its system id (a live process with a stuck loop,
  # or a closed port, is unhealthy). The station's API link is left alone.
  vehicle0:
    <<: *swarmtrack
    command: ["swarmtrack", "sim", "scenarios/paper.toml", "--vehicle", "0", "--host", "127.0.0.1", "--speed", "1", "--sim-listen-port", "14521", "--signing-key", "/keys/mavlink.key"]
    network_mode: "service:gcs"
    volumes: *signing-key
    depends_on:
      gcs:
        condition: service_started
    restart: "no"  # a restarted emulator would start its world again at t = 0
    healthcheck:
      <<: *emulator-health
      test: ["CMD", "swarmtrack", "probe", "127.0.0.1:18570", "--system", "1", "--timeout", "3"]

  vehicle1:
    <<: *swarmtrack
    command: ["swarmtrack", "sim", "scenarios/paper.toml", "--vehicle", "1", "--host", "127.0.0.1", "--speed", "1", "--sim-listen-port", "14522", "--signing-key", "/keys/mavlink.key"]
    network_mode: "service:gcs"
    volumes: *signing-key
    depends_on:
      gcs:
        condition: service_started
    restart: "no"  # a restarted emulator would start its world again at t = 0
    healthcheck:
      <<: *emulator-health
      test: ["CMD", "swarmtrack", "probe", "127.0.0.1:18571", "--system", "2", "--timeout", "3"]

  vehicle2:
    <<: *swarmtrack
    command: ["swarmtrack", "sim", "scenarios/paper.toml", "--vehicle", "2", "--host", "127.0.0.1", "--speed", "1", "--sim-listen-port", "14523", "--signing-key", "/keys/mavlink.key"]
    network_mode: "service:gcs"
    volumes: *signing-key
    depends_on:
      gcs:
        condition: service_started
    restart: "no"  # a restarted emulator would start its world again at t = 0
    healthcheck:
      <<: *emulator-health
      test: ["CMD", "swarmtrack", "probe", "127.0.0.1:18572", "--system", "3", "--timeout", "3"]

networks:
  swarm:
    driver: bridge

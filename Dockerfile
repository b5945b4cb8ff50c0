# swarmtrack: the ground station (REST API on :8000) and the MAVLink vehicle emulators, one
# image for both (docker-compose.yml runs it as each service).
FROM python:3.11-slim

# gcc: CILQG's generated C (Jacobians, costs, forward pass) and its C backward pass are compiled
# once (planner/compiled.py); without a compiler the interpreted functions and NumPy give the
# same results several times slower.
RUN apt-get update \
    && apt-get install -y --no-install-recommends gcc libc6-dev \
    && rm -rf /var/lib/apt/lists/*

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    SWARMTRACK_CACHE=/opt/swarmtrack/cache

# the package: metadata first, then the six packages pyproject.toml lists
WORKDIR /src
COPY pyproject.toml README.md ./
COPY planner ./planner
COPY vehicle_sim ./vehicle_sim
COPY gcs ./gcs
COPY api ./api
COPY swarmlink ./swarmlink
COPY swarmtrack ./swarmtrack
RUN pip install . && rm -rf /src/build

# scenario files are read by path (pip install . does not ship scenarios/); commands run here
WORKDIR /app
COPY scenarios ./scenarios

# build the compiled CasADi functions into the image's cache (about 15 s, once)
RUN swarmtrack simulate scenarios/paper.toml --duration 2 --json --output /tmp/warmup.npz \
    && rm -f /tmp/warmup.npz

# REST API (ground station); MAVLink GCS links of the emulated vehicles 0-2 (QGroundControl)
EXPOSE 8000/tcp 18570/udp 18571/udp 18572/udp

CMD ["swarmtrack", "--help"]

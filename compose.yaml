# The grid spread over containers: the official Zenoh router image, the aquifer,
# the coordinator, the recorder and N building agents, all connecting to the
# router by explicit endpoint (no multicast scouting anywhere).
#
#   RUN_ID=demo SCENARIO=default docker compose up --build --scale building=10
#
# Outputs (traffic.mcap, per-process statistics) land in ./logs/$RUN_ID/.
# Each building replica claims a free building id of the scenario (--id auto).

services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/[::]:7447", "--no-multicast-scouting"]
    ports:
      - "7447:7447"

  recorder:
    build: .
    image: ates-grid:0.1.0
    environment:
      PYTHONUNBUFFERED: "1"
    volumes:
      - ./logs:/logs
    depends_on:
      - router
    command: ["python", "-m", "grid.recorder", "--connect", "tcp/router:7447", "--run-id", "${RUN_ID:-compose}", "--out", "/logs/${RUN_ID:-compose}/traffic.mcap", "--stats-file", "/logs/${RUN_ID:-compose}/proc/recorder.json"]

  aquifer:
    build: .
    image: ates-grid:0.1.0
    environment:
      PYTHONUNBUFFERED: "1"
    volumes:
      - ./logs:/logs
    depends_on:
      - router
    command: ["python", "-m", "aquifer", "--connect", "tcp/router:7447", "--run-id", "${RUN_ID:-compose}", "--scenario", "${SCENARIO:-default}", "--stats-file", "/logs/${RUN_ID:-compose}/proc/aquifer.json"]

  coordinator:
    build: .
    image: ates-grid:0.1.0
    environment:
      PYTHONUNBUFFERED: "1"
    volumes:
      - ./logs:/logs
    depends_on:
      - router
    command: ["python", "-m", "coordinator", "--connect", "tcp/router:7447", "--run-id", "${RUN_ID:-compose}", "--scenario", "${SCENARIO:-default}", "--wait-for", "aquifer", "--wait-for", "recorder", "--stats-file", "/logs/${RUN_ID:-compose}/proc/coordinator.json"]

  building:
    build: .
    image: ates-grid:0.1.0
    environment:
      PYTHONUNBUFFERED: "1"
    volumes:
      - ./logs:/logs
    depends_on:
      - router
    command: ["python", "-m", "agents", "--id", "auto", "--connect", "tcp/router:7447", "--run-id", "${RUN_ID:-compose}", "--scenario", "${SCENARIO:-default}", "--stats-file", "/logs/${RUN_ID:-compose}/proc/agent-{id}.json"]
    deploy:
      replicas: 10

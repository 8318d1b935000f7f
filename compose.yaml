# The grid spread over containers: the official Zenoh router image, the aquifer,
# the coordinator, the recorder and N building agents, all connecting to the
# router by explicit endpoint (no multicast scouting anywhere).
#
#   RUN_ID=demo SCENARIO=default docker compose up --build --scale building=10
#
# Outputs (traffic.mcap, per-process statistics) land in ./logs/$RUN_ID/.
# Each building replica claims a free building id of the scenario (--id auto).
#
# Secure variant (profile "secure", docs/security.md): TLS with mutual
# authentication, one user/password per role and a default-deny access-control
# policy in the router. Make the files first, then start the profile:
#
#   grid certs ./certs --scenario default --run-id demo --host router-secure --path-root /certs
#   RUN_ID=demo docker compose --profile secure up --build
#
# Each service mounts only its own key, certificate and Zenoh config, plus the
# CA certificate; the router also mounts credentials.txt. A building's
# credentials name its id, so secure buildings are one service per id
# (b01-secure below; copy it for b02 ... bNN).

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
    command: ["python", "-m", "grid.record.recorder", "--connect", "tcp/router:7447", "--run-id", "${RUN_ID:-compose}", "--out", "/logs/${RUN_ID:-compose}/traffic.mcap", "--stats-file", "/logs/${RUN_ID:-compose}/proc/recorder.json"]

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

  # Agent hosts (profile "hosts", docs/scaling.md): one service per machine. Each imports
  # the agent's modules once and forks one process per building (each its own Zenoh
  # session, log and statistics). On several machines each machine runs its own router,
  # meshed with the first (router-b below), and its host connects to its own router:
  #
  #   RUN_ID=demo docker compose --profile hosts up --build router recorder aquifer coordinator router-b agent-host-a agent-host-b
  agent-host-a:
    profiles: ["hosts"]
    build: .
    image: ates-grid:0.1.0
    environment:
      PYTHONUNBUFFERED: "1"
    volumes:
      - ./logs:/logs
    depends_on:
      - router
    command: ["python", "-m", "agents", "--ids", "b01-b05", "--name", "agent-host-a", "--connect", "tcp/router:7447", "--run-id", "${RUN_ID:-compose}", "--scenario", "${SCENARIO:-default}", "--stats-file", "/logs/${RUN_ID:-compose}/proc/agent-host-a.json", "--agent-log-dir", "/logs/${RUN_ID:-compose}/proc"]
  router-b:
    profiles: ["hosts"]
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/[::]:7447", "--connect", "tcp/router:7447", "--no-multicast-scouting"]
    depends_on:
      - router
  agent-host-b:
    profiles: ["hosts"]
    build: .
    image: ates-grid:0.1.0
    environment:
      PYTHONUNBUFFERED: "1"
    volumes:
      - ./logs:/logs
    depends_on:
      - router-b
    command: ["python", "-m", "agents", "--ids", "b06-b10", "--name", "agent-host-b", "--connect", "tcp/router-b:7447", "--run-id", "${RUN_ID:-compose}", "--scenario", "${SCENARIO:-default}", "--stats-file", "/logs/${RUN_ID:-compose}/proc/agent-host-b.json", "--agent-log-dir", "/logs/${RUN_ID:-compose}/proc"]
  router-secure:
    profiles: ["secure"]
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/certs/zenoh/router.json5", "--listen", "tls/[::]:7448", "--no-multicast-scouting"]
    ports:
      - "7448:7448"
    volumes:
      - ./certs/zenoh/router.json5:/certs/zenoh/router.json5:ro
      - ./certs/router.key:/certs/router.key:ro
      - ./certs/router.pem:/certs/router.pem:ro
      - ./certs/ca.pem:/certs/ca.pem:ro
      - ./certs/credentials.txt:/certs/credentials.txt:ro

  recorder-secure:
    profiles: ["secure"]
    build: .
    image: ates-grid:0.1.0
    environment:
      PYTHONUNBUFFERED: "1"
    volumes:
      - ./logs:/logs
      - ./certs/zenoh/recorder.json5:/certs/zenoh/recorder.json5:ro
      - ./certs/recorder.key:/certs/recorder.key:ro
      - ./certs/recorder.pem:/certs/recorder.pem:ro
      - ./certs/ca.pem:/certs/ca.pem:ro
    depends_on:
      - router-secure
    command: ["python", "-m", "grid.record.recorder", "--connect", "tls/router-secure:7448", "--zenoh-config", "/certs/zenoh/recorder.json5", "--run-id", "${RUN_ID:-compose}", "--out", "/logs/${RUN_ID:-compose}/traffic.mcap", "--stats-file", "/logs/${RUN_ID:-compose}/proc/recorder.json"]

  aquifer-secure:
    profiles: ["secure"]
    build: .
    image: ates-grid:0.1.0
    environment:
      PYTHONUNBUFFERED: "1"
    volumes:
      - ./logs:/logs
      - ./certs/zenoh/aquifer.json5:/certs/zenoh/aquifer.json5:ro
      - ./certs/aquifer.key:/certs/aquifer.key:ro
      - ./certs/aquifer.pem:/certs/aquifer.pem:ro
      - ./certs/ca.pem:/certs/ca.pem:ro
    depends_on:
      - router-secure
    command: ["python", "-m", "aquifer", "--connect", "tls/router-secure:7448", "--zenoh-config", "/certs/zenoh/aquifer.json5", "--run-id", "${RUN_ID:-compose}", "--scenario", "${SCENARIO:-default}", "--stats-file", "/logs/${RUN_ID:-compose}/proc/aquifer.json"]

  coordinator-secure:
    profiles: ["secure"]
    build: .
    image: ates-grid:0.1.0
    environment:
      PYTHONUNBUFFERED: "1"
    volumes:
      - ./logs:/logs
      - ./certs/zenoh/coordinator.json5:/certs/zenoh/coordinator.json5:ro
      - ./certs/coordinator.key:/certs/coordinator.key:ro
      - ./certs/coordinator.pem:/certs/coordinator.pem:ro
      - ./certs/ca.pem:/certs/ca.pem:ro
    depends_on:
      - router-secure
    command: ["python", "-m", "coordinator", "--connect", "tls/router-secure:7448", "--zenoh-config", "/certs/zenoh/coordinator.json5", "--run-id", "${RUN_ID:-compose}", "--scenario", "${SCENARIO:-default}", "--wait-for", "aquifer", "--wait-for", "recorder", "--stats-file", "/logs/${RUN_ID:-compose}/proc/coordinator.json"]

  b01-secure:
    profiles: ["secure"]
    build: .
    image: ates-grid:0.1.0
    environment:
      PYTHONUNBUFFERED: "1"
    volumes:
      - ./logs:/logs
      - ./certs/zenoh/b01.json5:/certs/zenoh/b01.json5:ro
      - ./certs/b01.key:/certs/b01.key:ro
      - ./certs/b01.pem:/certs/b01.pem:ro
      - ./certs/ca.pem:/certs/ca.pem:ro
    depends_on:
      - router-secure
    command: ["python", "-m", "agents", "--id", "b01", "--connect", "tls/router-secure:7448", "--zenoh-config", "/certs/zenoh/b01.json5", "--run-id", "${RUN_ID:-compose}", "--scenario", "${SCENARIO:-default}", "--stats-file", "/logs/${RUN_ID:-compose}/proc/agent-b01.json"]

# SCOUT on one host: `docker compose up --build` runs the router, the four services and one mission; the mission's
# outputs and the graph's persisted state land in ./out (bind-mounted at /data/out, override with SCOUT_OUT).
# Variants (docs/deployment.md has the exact commands):
#   GPU for perception:  docker compose -f compose.yaml -f deploy/compose.gpu.yaml up --build
#   paper's openvocab:   docker compose -f compose.yaml -f deploy/compose.openvocab.yaml [-f deploy/compose.gpu.yaml] up
#   secured transport:   scripts/make_certs.sh out/certs && docker compose -f compose.yaml -f deploy/compose.secure.yaml up
# Each service can be moved to another host: point SCOUT_BUS__CONNECT at the router (tcp/ROUTER_HOST:7447).
name: scout

x-bus-env: &bus-env
  SCOUT_BUS__MODE: client           # clients only talk to the router: one place for routing, auth and access control
  SCOUT_BUS__CONNECT: tcp/router:7447
  SCOUT_BUS__ROBOT: ${SCOUT_ROBOT:-robot0}
  SCOUT_BUS__SHARED_MEMORY: "false"  # containers do not share /dev/shm
  SCOUT_BUS__OPEN_TIMEOUT_S: "60"    # keep retrying while the router container comes up
  SCOUT_LOG_LEVEL: ${SCOUT_LOG_LEVEL:-INFO}

# A service is healthy while its liveliness token scout/<robot>/alive/<service> is on the router.
# No start_interval: Docker Engine before 25 (20.10 on the development machines) refuses the key, and a short interval
# does the same job on every engine (each check is one short-lived client session, about 0.5 s of CPU).
x-health: &health
  interval: 5s
  timeout: 5s
  retries: 3
  start_period: 180s                # first start loads models and meshes

x-service: &service
  init: true                        # PID 1 forwards SIGTERM, so services close their Zenoh sessions and exit
  restart: on-failure
  # The default, stated: with a stop signal set, Docker keeps the restart policy after `docker kill --signal X` for any
  # other X (a crash as far as the policy is concerned); without one every `docker kill` disables it.
  stop_signal: SIGTERM
  depends_on:
    router: {condition: service_started}

x-data: &data ${SCOUT_OUT:-./out}:/data/out
# Images: one Dockerfile, one dependency group each (docker/Dockerfile; sizes in docs/deployment.md).
x-build: &build {context: ., dockerfile: docker/Dockerfile}

services:
  router:
    image: eclipse/zenoh:1.10.2
    init: true
    restart: unless-stopped
    command: ["--no-multicast-scouting", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["${SCOUT_ROUTER_PORT:-7447}:7447"]   # services on other hosts connect here (host port: SCOUT_ROUTER_PORT)

  sim:
    <<: *service
    build: {<<: *build, args: {EXTRAS: sim}}
    command: ["python", "-m", "services.sim"]
    environment:
      <<: *bus-env
      SCOUT_SCENARIO: ${SCOUT_SCENARIO:-challenging}
      SCOUT_SEED: ${SCOUT_SEED:-0}
      SCOUT_PUBLISH_SEGMENTATION: "false"
      SCOUT_STATE_DIR: /data/out/state/sim     # a restarted sim resumes at the robot's last pose
    volumes: [*data]
    healthcheck: {<<: *health, test: ["CMD", "python", "deploy/healthcheck.py", "sim"]}

  perception:
    <<: *service
    build: {<<: *build, args: {EXTRAS: perception}}
    command: ["python", "-m", "services.perception"]
    environment:
      <<: *bus-env
      SCOUT_BACKEND: ${SCOUT_PERCEPTION:-embedded}
      SCOUT_SEED: ${SCOUT_SEED:-0}
    healthcheck: {<<: *health, test: ["CMD", "python", "deploy/healthcheck.py", "perception"]}

  graph:
    <<: *service
    build: {<<: *build, args: {EXTRAS: graph}}
    command: ["python", "-m", "services.graph"]
    environment:
      <<: *bus-env
      SCOUT_STATE_DIR: /data/out/graph-state
      SCOUT_CONFIG: ${SCOUT_GRAPH_CONFIG:-}     # empty: the defaults (fitted for embedded); docs/deployment.md
    volumes: [*data]
    healthcheck: {<<: *health, test: ["CMD", "python", "deploy/healthcheck.py", "graph"]}

  planner:
    <<: *service
    build: {<<: *build, args: {EXTRAS: planner}}
    command: ["python", "-m", "services.planner"]
    environment:
      <<: *bus-env
      SCOUT_STATE_DIR: /data/out/state/planner  # a restarted planner resumes the running mission
      SCOUT_CONFIG: ${SCOUT_PLANNER_CONFIG:-}   # empty: the defaults (fitted for embedded); docs/deployment.md
    volumes: [*data]
    healthcheck: {<<: *health, test: ["CMD", "python", "deploy/healthcheck.py", "planner"]}

  mission:
    <<: *service
    build: {<<: *build, args: {EXTRAS: eval, EXCLUDE: rerun-sdk}}   # scores and plots; no viewer
    restart: "no"                   # one mission, then the container exits with the mission's status
    depends_on:
      router: {condition: service_started}
      sim: {condition: service_healthy}
      perception: {condition: service_healthy}
      graph: {condition: service_healthy}
      planner: {condition: service_healthy}
    environment:
      <<: *bus-env
    volumes: [*data]
    command: ["scout", "run", "--connect", "tcp/router:7447", "--scenario", "${SCOUT_SCENARIO:-challenging}",
              "--method", "${SCOUT_METHOD:-scout}", "--perception", "${SCOUT_PERCEPTION:-embedded}",
              "--seed", "${SCOUT_SEED:-0}", "--robot", "${SCOUT_ROBOT:-robot0}", "--out", "/data/out/compose-mission",
              "--max-observations", "${SCOUT_MAX_OBSERVATIONS:-50}"]

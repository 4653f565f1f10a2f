# SCOUT on one host: `docker compose up` runs the router, the four services and one mission; outputs land in
# ./out (mounted at /data/out). Each service can be moved to another host: point SCOUT_BUS__CONNECT at the router.
name: scout

x-service: &service
  init: true                      # PID 1 forwards SIGTERM, so services close their Zenoh sessions and exit
  restart: on-failure
  depends_on: [router]
  volumes:
    - ./out:/data/out
  environment: &bus-env
    SCOUT_BUS__MODE: client
    SCOUT_BUS__CONNECT: tcp/router:7447
    SCOUT_BUS__ROBOT: ${SCOUT_ROBOT:-robot0}
    SCOUT_LOG_LEVEL: INFO

services:
  router:
    image: eclipse/zenoh:1.10.2
    init: true
    restart: unless-stopped
    command: ["--no-multicast-scouting", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]

  sim:
    <<: *service
    build: {context: ., dockerfile: docker/Dockerfile, args: {EXTRAS: sim}}
    command: ["python", "-m", "services.sim"]
    environment:
      <<: *bus-env
      SCOUT_SCENARIO: ${SCOUT_SCENARIO:-challenging}
      SCOUT_PUBLISH_SEGMENTATION: "false"

  perception:
    <<: *service
    build: {context: ., dockerfile: docker/Dockerfile, args: {EXTRAS: perception}}
    command: ["python", "-m", "services.perception"]
    environment:
      <<: *bus-env
      SCOUT_BACKEND: ${SCOUT_PERCEPTION:-embedded}

  graph:
    <<: *service
    build: {context: ., dockerfile: docker/Dockerfile, args: {EXTRAS: graph}}
    command: ["python", "-m", "services.graph"]
    environment:
      <<: *bus-env
      SCOUT_STATE_DIR: /data/out/graph-state

  planner:
    <<: *service
    build: {context: ., dockerfile: docker/Dockerfile, args: {EXTRAS: planner}}
    command: ["python", "-m", "services.planner"]

  mission:
    <<: *service
    build: {context: ., dockerfile: docker/Dockerfile, args: {EXTRAS: "sim,graph,eval"}}
    restart: "no"
    depends_on: [router, sim, perception, graph, planner]
    command: ["scout", "run", "--connect", "tcp/router:7447", "--scenario", "${SCOUT_SCENARIO:-challenging}",
              "--method", "${SCOUT_METHOD:-scout}", "--out", "/data/out/compose-mission"]

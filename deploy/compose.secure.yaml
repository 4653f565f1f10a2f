# Secured transport: TLS with client certificates (mTLS), user/password authentication and the access-control
# policy of common/security.py on the router (deploy/zenoh/router-secure.json5). Make the test CA first:
#   scripts/make_certs.sh out/certs
#   docker compose -f compose.yaml -f deploy/compose.secure.yaml up --build
# SCOUT_CERTS names another folder. Each service authenticates as itself (user = certificate CN = service; the
# mission tool is "launcher") and may write only its own keys. Services stay in client mode: the router is the only
# place traffic flows through, so the ACL cannot be bypassed peer to peer.
x-tls: &tls
  SCOUT_BUS__CONNECT: tls/router:7447
  SCOUT_BUS__TLS_ROOT_CA: /certs/ca.pem
  SCOUT_BUS__MTLS: "true"

x-certs: &certs ${SCOUT_CERTS:-./out/certs}:/certs:ro

services:
  router:
    command: ["-c", "/etc/zenoh/router-secure.json5", "--no-multicast-scouting"]
    volumes:
      - ./deploy/zenoh/router-secure.json5:/etc/zenoh/router-secure.json5:ro
      - *certs

  sim:
    env_file: ["${SCOUT_CERTS:-./out/certs}/sim.env"]   # SCOUT_BUS__USER / SCOUT_BUS__PASSWORD
    environment:
      <<: *tls
      SCOUT_BUS__TLS_CERT: /certs/sim.pem
      SCOUT_BUS__TLS_KEY: /certs/sim.key
    volumes: [*certs]

  perception:
    env_file: ["${SCOUT_CERTS:-./out/certs}/perception.env"]   # SCOUT_BUS__USER / SCOUT_BUS__PASSWORD
    environment:
      <<: *tls
      SCOUT_BUS__TLS_CERT: /certs/perception.pem
      SCOUT_BUS__TLS_KEY: /certs/perception.key
    volumes: [*certs]

  graph:
    env_file: ["${SCOUT_CERTS:-./out/certs}/graph.env"]   # SCOUT_BUS__USER / SCOUT_BUS__PASSWORD
    environment:
      <<: *tls
      SCOUT_BUS__TLS_CERT: /certs/graph.pem
      SCOUT_BUS__TLS_KEY: /certs/graph.key
    volumes: [*certs]

  planner:
    env_file: ["${SCOUT_CERTS:-./out/certs}/planner.env"]   # SCOUT_BUS__USER / SCOUT_BUS__PASSWORD
    environment:
      <<: *tls
      SCOUT_BUS__TLS_CERT: /certs/planner.pem
      SCOUT_BUS__TLS_KEY: /certs/planner.key
    volumes: [*certs]

  mission:
    env_file: ["${SCOUT_CERTS:-./out/certs}/launcher.env"]   # SCOUT_BUS__USER / SCOUT_BUS__PASSWORD
    environment:
      <<: *tls
      SCOUT_BUS__TLS_CERT: /certs/launcher.pem
      SCOUT_BUS__TLS_KEY: /certs/launcher.key
    volumes: [*certs]
    # When joining (--connect) the launcher reads SCOUT_BUS__* like a service: these credentials apply.
    command: ["scout", "run", "--connect", "tls/router:7447", "--scenario", "${SCOUT_SCENARIO:-challenging}",
              "--method", "${SCOUT_METHOD:-scout}", "--perception", "${SCOUT_PERCEPTION:-embedded}",
              "--seed", "${SCOUT_SEED:-0}", "--robot", "${SCOUT_ROBOT:-robot0}", "--out", "/data/out/compose-mission",
              "--max-observations", "${SCOUT_MAX_OBSERVATIONS:-50}"]

#!/usr/bin/env bash
# End-to-end test of the compose deployment on a real Docker Engine (`make compose-test`; .ci/run calls it after
# `make test`). Not part of the pytest suite: it needs an engine and takes minutes.
#
#   1. engine: ../shared/tools/container-engine/setup.sh (Docker Engine 20.10 + Compose v2 on machines without a
#      registry; SCOUT_SHARED_TOOLS=DIR names another tools folder). Missing tool: exit 2 with a message, no skip.
#   2. build: `docker compose build` (every image; their sizes are printed).
#   3. plain: the README's `docker compose up --abort-on-container-exit --exit-code-from mission`; the mission's exit
#      code, its outputs (summary, metrics in [0, 1], graph.json loadable) and every service's exit code after
#      compose stopped it with SIGTERM (0) are checked.
#   4. secured: compose.yaml + deploy/compose.secure.yaml with fresh certificates (TLS with client certificates,
#      user/password, ACL): perception's credentials putting on planner/goal are refused by the router while its own
#      key is delivered, a wrong password is refused, and the mission completes.
#   5. restarts: while a mission runs, each service container is killed once (`docker kill --signal SIGUSR1`: no
#      service handles it, so the process dies at once without any cleanup, like a crash) and comes back by its
#      `restart: on-failure` policy; the mission completes. A plain `docker kill` (SIGKILL) would not do: Docker
#      treats it as a manual stop and disables the restart policy until the next start; so does any signal when the
#      container has no stop signal set, hence `stop_signal: SIGTERM` in compose.yaml.
# Outputs: out/compose-test/<phase>/ (mission folders, compose logs), timings in out/compose-test/timings.txt.
# Teardown on every exit (trap): the test's compose project is taken down (containers, networks, volumes); the
# images stay as build cache; the Docker daemon is stopped only if this script started it.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
cd "$ROOT"
T0=$(date +%s)
say() { echo "compose-test: [$(( $(date +%s) - T0 ))s] $*"; }
die() { echo "compose-test: FAIL: $*" >&2; exit 1; }

# The tools folder: SCOUT_SHARED_TOOLS, else ../shared/tools next to the repository, else the machines' fixed
# /work/shared/tools (a clone elsewhere, e.g. CI's clean clone, still finds it)
if [ -n "${SCOUT_SHARED_TOOLS:-}" ]; then
  TOOLS=$SCOUT_SHARED_TOOLS
elif [ -f "$ROOT/../shared/tools/container-engine/setup.sh" ]; then
  TOOLS=$ROOT/../shared/tools
else
  TOOLS=/work/shared/tools
fi
SETUP=$TOOLS/container-engine/setup.sh
if [ ! -f "$SETUP" ]; then
  echo "compose-test: FAIL: no container-engine tool at $SETUP. This test needs a Docker Engine; on the development" \
       "machines it comes from ../shared/tools/container-engine/setup.sh next to the repository or from" \
       "/work/shared/tools (set" \
       "SCOUT_SHARED_TOOLS=DIR if the tools live elsewhere). Not skipped: the compose deployment is untested" \
       "without it." >&2
  exit 2
fi

PROJECT=${SCOUT_COMPOSE_TEST_PROJECT:-scout-compose-test}
OUT=$ROOT/out/compose-test
CAP=${SCOUT_COMPOSE_TEST_CAP:-12}            # observations per mission in the plain and secured phases
KILL_CAP=${SCOUT_COMPOSE_TEST_KILL_CAP:-90}  # room for four kills: the mission goes on while one restarts (~14 steps each)
MISSION_TIMEOUT=${SCOUT_COMPOSE_TEST_TIMEOUT:-900}
SCENARIO=${SCOUT_COMPOSE_TEST_SCENARIO:-challenging}
STATE=${CONTAINER_ENGINE_STATE:-$HOME/.cache/container-engine}

# --- engine ------------------------------------------------------------------------------------------------------
started_daemon=""
if ! DOCKER_HOST=unix://$STATE/docker.sock docker info >/dev/null 2>&1; then started_daemon=yes; fi
say "engine: $SETUP"
eval "$(bash "$SETUP")"
[ -n "${DOCKER_HOST:-}" ] || die "the engine tool printed no DOCKER_HOST"
docker info >/dev/null 2>&1 || die "no Docker daemon at $DOCKER_HOST after $SETUP"
dockerd_pid=""
if [ -n "$started_daemon" ] && [ -f "$STATE/dockerd.pid" ]; then dockerd_pid=$(cat "$STATE/dockerd.pid"); fi
say "engine $(docker version --format '{{.Server.Version}}'), $(docker compose version)"

exec 9>"$STATE/compose-test.lock"
flock -w 1800 9 || die "another compose-test holds $STATE/compose-test.lock"

PHASE_ARGS=()
teardown() {
  local code=$?
  set +e
  if [ ${#PHASE_ARGS[@]} -gt 0 ]; then
    docker compose "${PHASE_ARGS[@]}" logs --no-color --timestamps >"$OUT/${PHASE:-last}/compose.log" 2>&1
    docker compose "${PHASE_ARGS[@]}" down --volumes --remove-orphans --timeout 10 >/dev/null 2>&1
  fi
  # Containers of this project left by an earlier phase or an interrupted run.
  local left
  left=$(docker ps -aq --filter "label=com.docker.compose.project=$PROJECT")
  [ -n "$left" ] && docker rm -f $left >/dev/null 2>&1
  docker network ls -q --filter "label=com.docker.compose.project=$PROJECT" | xargs -r docker network rm >/dev/null 2>&1
  if [ -n "$dockerd_pid" ]; then
    say "stopping the Docker daemon this script started (pid $dockerd_pid)"
    kill "$dockerd_pid" 2>/dev/null
    for _ in $(seq 30); do kill -0 "$dockerd_pid" 2>/dev/null || break; sleep 1; done
  fi
  if [ $code -eq 0 ]; then say "PASS in $(( $(date +%s) - T0 )) s"; else say "FAILED (exit $code); logs in $OUT"; fi
  exit $code
}
trap teardown EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

rm -rf "$OUT"
mkdir -p "$OUT"
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
timing() { echo "$1 $2" >>"$OUT/timings.txt"; say "$1: $2 s"; }

# Polls CMD every second until it succeeds or TIMEOUT seconds pass (then fails with DESC).
wait_for() {
  local timeout=$1 desc=$2; shift 2
  local end=$(( $(date +%s) + timeout ))
  until "$@"; do
    [ "$(date +%s)" -lt "$end" ] || die "timed out after ${timeout}s waiting for $desc"
    sleep 1
  done
}

phase() {  # phase NAME [compose files...]: the compose command line of one phase, its output folder, a free port
  PHASE=$1; shift
  mkdir -p "$OUT/$PHASE"
  PHASE_ARGS=(-p "$PROJECT")
  local f
  for f in "$@"; do PHASE_ARGS+=(-f "$f"); done
  export SCOUT_OUT=$OUT/$PHASE/data SCOUT_ROUTER_PORT
  SCOUT_ROUTER_PORT=$(free_port)
  mkdir -p "$SCOUT_OUT"
  say "phase $PHASE (compose ${*}; router on host port $SCOUT_ROUTER_PORT; outputs in $SCOUT_OUT)"
}
end_phase() {
  docker compose "${PHASE_ARGS[@]}" logs --no-color --timestamps >"$OUT/$PHASE/compose.log" 2>&1 || true
  docker compose "${PHASE_ARGS[@]}" down --volumes --remove-orphans --timeout 10 >/dev/null
  PHASE_ARGS=()
}
cid() { docker compose "${PHASE_ARGS[@]}" ps -a -q "$1"; }
check_outputs() {  # check_outputs CAP: the mission folder, checked inside the mission image (networkx is there)
  docker run --rm --network none -v "$SCOUT_OUT:/data/out:ro" -v "$ROOT/scripts/compose_check.py:/check.py:ro" \
    "$PROJECT-mission" python /check.py outputs /data/out/compose-mission --cap "$1" | tee -a "$OUT/results.txt"
  [ "${PIPESTATUS[0]}" -eq 0 ] || die "phase $PHASE: mission outputs"
}
check_sigterm_exits() {  # every service container stopped by compose (SIGTERM through init) exited 0
  local svc code
  for svc in router sim perception graph planner; do
    code=$(docker inspect -f '{{.State.ExitCode}}' "$(cid "$svc")")
    echo "$PHASE: $svc exit code after SIGTERM: $code" | tee -a "$OUT/results.txt"
    [ "$code" = 0 ] || die "phase $PHASE: $svc exited $code on SIGTERM (logs: $OUT/$PHASE/compose.log)"
  done
}

export SCOUT_SCENARIO=$SCENARIO SCOUT_METHOD=scout SCOUT_PERCEPTION=embedded SCOUT_SEED=0
export COMPOSE_PROJECT_NAME=$PROJECT

# --- build -------------------------------------------------------------------------------------------------------
t=$(date +%s)
say "building the images"
docker compose -p "$PROJECT" -f compose.yaml build >"$OUT/build.log" 2>&1 || { tail -30 "$OUT/build.log" >&2; die "build"; }
timing build $(( $(date +%s) - t ))
for svc in sim perception graph planner mission; do
  echo "image $PROJECT-$svc $(docker image inspect -f '{{.Size}}' "$PROJECT-$svc" | awk '{printf "%.0f MB", $1/1e6}')"
done | tee "$OUT/images.txt"
# What each service image can import: its own service, and no deep-learning framework (only openvocab brings one).
for svc in sim perception graph planner; do
  docker run --rm --network none "$PROJECT-$svc" python -c "
import importlib, importlib.util as u, sys
importlib.import_module('services.$svc.node')
bad = [m for m in ('torch', 'tensorflow', 'transformers', 'jax') if u.find_spec(m)]
sys.exit(f'$svc image holds {bad}' if bad else 0)" || die "the $svc image"
done
say "each service image imports its node module and holds no deep-learning framework"

# --- plain -------------------------------------------------------------------------------------------------------
phase plain compose.yaml
export SCOUT_MAX_OBSERVATIONS=$CAP
t=$(date +%s)
set +e
timeout "$MISSION_TIMEOUT" docker compose "${PHASE_ARGS[@]}" up --abort-on-container-exit --exit-code-from mission \
  >"$OUT/plain/up.log" 2>&1
code=$?
set -e
timing plain-mission $(( $(date +%s) - t ))
[ $code -eq 0 ] || { tail -40 "$OUT/plain/up.log" >&2; die "plain: docker compose up exited $code (mission's exit code)"; }
grep -E "step +[0-9]+/|mission done|stopped:" "$OUT/plain/up.log" | tail -3
check_outputs "$CAP"
check_sigterm_exits
end_phase

# --- secured -----------------------------------------------------------------------------------------------------
phase secure compose.yaml deploy/compose.secure.yaml
export SCOUT_CERTS=$OUT/secure/certs
scripts/make_certs.sh "$SCOUT_CERTS" >"$OUT/secure/certs.log" 2>&1 || die "make_certs.sh"
t=$(date +%s)
timeout "$MISSION_TIMEOUT" docker compose "${PHASE_ARGS[@]}" up -d --wait router sim perception graph planner \
  >"$OUT/secure/up.log" 2>&1 || { tail -30 "$OUT/secure/up.log" >&2; die "secure: services did not become healthy"; }
timing secure-services-healthy $(( $(date +%s) - t ))
docker compose "${PHASE_ARGS[@]}" run --rm --no-deps -T -v "$ROOT/scripts/compose_check.py:/check.py:ro" \
  perception python /check.py acl --own perception/observations --foreign planner/goal | tee -a "$OUT/results.txt"
[ "${PIPESTATUS[0]}" -eq 0 ] || die "secure: the ACL probe"
t=$(date +%s)
set +e
timeout "$MISSION_TIMEOUT" docker compose "${PHASE_ARGS[@]}" up --exit-code-from mission mission \
  >>"$OUT/secure/up.log" 2>&1
code=$?
set -e
timing secure-mission $(( $(date +%s) - t ))
[ $code -eq 0 ] || { tail -40 "$OUT/secure/up.log" >&2; die "secure: mission exited $code"; }
check_outputs "$CAP"
docker compose "${PHASE_ARGS[@]}" stop --timeout 10 >/dev/null
check_sigterm_exits
end_phase
unset SCOUT_CERTS

# --- restarts ----------------------------------------------------------------------------------------------------
phase restart compose.yaml
export SCOUT_MAX_OBSERVATIONS=$KILL_CAP
# The lawnmower runs its whole sweep (it never stops on convergence), so the mission is still running at the fourth
# kill; SCOUT with issue 14's perception can converge after about 20 views, before the graph and planner are killed.
# The planner's resume is the same code for both methods (the lawnmower resumes at its persisted sweep index).
export SCOUT_METHOD=lawnmower
mission_step() {  # the last step the mission printed
  docker logs "$(cid mission)" 2>&1 | grep -oE '^step +[0-9]+/' | tail -1 | grep -oE '[0-9]+' || echo 0
}
mission_at() { [ "$(mission_step)" -ge "$1" ]; }
mission_running() { [ "$(docker inspect -f '{{.State.Status}}' "$(cid mission)")" = running ]; }
restarted() {  # restarted SVC N: restart count N, running, healthy again
  local c; c=$(cid "$1")
  [ "$(docker inspect -f '{{.RestartCount}} {{.State.Status}} {{.State.Health.Status}}' "$c")" = "$2 running healthy" ]
}
t=$(date +%s)
timeout "$MISSION_TIMEOUT" docker compose "${PHASE_ARGS[@]}" up -d >"$OUT/restart/up.log" 2>&1 \
  || { tail -30 "$OUT/restart/up.log" >&2; die "restart: compose up -d"; }
wait_for 300 "the mission's first step" mission_at 1
step=$(mission_step)
for svc in sim perception graph planner; do
  mission_running || die "restart: the mission ended before $svc was killed (raise SCOUT_COMPOSE_TEST_KILL_CAP)"
  before=$(mission_step)
  say "killing $svc at mission step $before"
  docker kill --signal SIGUSR1 "$(cid "$svc")" >/dev/null
  wait_for 240 "$svc to be restarted by its policy and healthy" restarted "$svc" 1
  say "$svc back (restart count 1, healthy) at mission step $(mission_step)"
  echo "restart: $svc killed at step $before, back at step $(mission_step)" >>"$OUT/results.txt"
  step=$(( $(mission_step) + 1 ))
  [ "$svc" = planner ] || wait_for 300 "the mission to go on to step $step after $svc came back" mission_at "$step"
done
set +e
code=$(timeout "$MISSION_TIMEOUT" docker wait "$(cid mission)")
set -e
timing restart-mission $(( $(date +%s) - t ))
docker logs "$(cid mission)" >"$OUT/restart/mission.log" 2>&1
[ "$code" = 0 ] || { tail -40 "$OUT/restart/mission.log" >&2; die "restart: mission exited ${code:-(timeout)}"; }
grep -E "restarted|back after an outage|resumed" "$OUT/restart/mission.log" | head -8 || true
for svc in sim perception graph planner; do
  n=$(docker inspect -f '{{.RestartCount}}' "$(cid "$svc")")
  echo "restart: $svc restart count $n" | tee -a "$OUT/results.txt"
  [ "$n" = 1 ] || die "restart: $svc restarted $n times, expected once"
done
check_outputs "$KILL_CAP"
end_phase

timing total $(( $(date +%s) - T0 ))

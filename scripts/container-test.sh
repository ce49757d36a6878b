#!/usr/bin/env bash
# Prove the container stack works on this machine, end to end:
#   install Docker (Debian's docker.io + docker-compose) and debootstrap if missing,
#   start dockerd (host networking only: --bridge=none --iptables=false) if none runs,
#   build the base image (debootstrap + docker import) if missing, the wheelhouse if empty,
#   build the project image (legacy builder), validate docker-compose.yml,
#   bring router, netem, vehicle and ground up with an impairment and a setpoint,
#   fly a fleet of three (fleet-up) beside them,
#   wait until every service is healthy, fly, check that the vehicle holds the setpoint
#   (a one-shot `check` container reading LOCAL_POSITION_NED through the router),
#   stop (every process must exit 0 and write its summary), tear down, print timings.
# Exit status 0 only if every step passed.  Needs root.  Only loopback traffic is involved.
#
# Environment (all optional):
#   FLY_S=20                  seconds of flight before the check
#   WAVEHIL_DELAY_MS=200 WAVEHIL_LOSS=0.1 WAVEHIL_SETPOINTS=2:1,0.5,-2,0 WAVEHIL_TOLERANCE_M=0.3
#   WAVEHIL_ROUTER_PORT=7447  (a free port is picked if it is taken)
#   FLEET=1                   also fly vehicle 2 (profile fleet) and check it
#   FLEET_UP=3 FLEET_UP_S=8   a fleet of 3 vehicles (`fleet-up`: wavehil up --vehicles 3 in one container,
#                             ids 11-13) for 8 s through the same router, every vehicle stable; 0 skips it
#   KEEP_DOCKERD=1            leave a dockerd this script started running
#   KEEP_IMAGES=1             (default) keep the images; KEEP_IMAGES=0 removes wavehil:ci-test
#   WORK=/tmp/...             where logs go (default: a new temp dir)
set -euo pipefail
cd "$(dirname "$0")/.."
REPO="$PWD"

WORK="${WORK:-$(mktemp -d /tmp/wavehil-container-test.XXXXXX)}"
mkdir -p "$WORK"
export COMPOSE_PROJECT_NAME="${COMPOSE_PROJECT_NAME:-wavehil-ci}"
export WAVEHIL_IMAGE="${WAVEHIL_IMAGE:-wavehil:ci-test}"
export BASE_IMAGE="${BASE_IMAGE:-wavehil-base:bookworm}"
export WAVEHIL_DELAY_MS="${WAVEHIL_DELAY_MS:-200}"
export WAVEHIL_LOSS="${WAVEHIL_LOSS:-0.1}"
export WAVEHIL_SETPOINTS="${WAVEHIL_SETPOINTS:-2:1,0.5,-2,0}"
export WAVEHIL_TOLERANCE_M="${WAVEHIL_TOLERANCE_M:-0.3}"
export WAVEHIL_CHECK_TIMEOUT_S="${WAVEHIL_CHECK_TIMEOUT_S:-20}"
export WAVEHIL_RUN_DIR="$WORK/run"
export WAVEHIL_CONFIG_DIR="$WORK/config"   # holds this test's MAVLink signing key (signing.key)
FLY_S="${FLY_S:-20}"
FLEET="${FLEET:-0}"
FLEET_UP="${FLEET_UP:-3}"
FLEET_UP_S="${FLEET_UP_S:-8}"
mkdir -p "$WAVEHIL_RUN_DIR"
mkdir -p "$WAVEHIL_CONFIG_DIR"
# every container signs and verifies with the key the compose file names (/config/signing.key), as
# `wavehil keygen --out docker/config/signing.key` would make it; a test key, used by this run only
( umask 077; python3 -c 'import secrets; print(secrets.token_hex(32))' >"$WAVEHIL_CONFIG_DIR/signing.key" )

T_START=$(date +%s.%N)
PHASES=()
PHASE_NAME=""
PHASE_T0=""
STARTED_DOCKERD=""
STACK_UP=0

since() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'; }
log() { printf '[container-test %6ss] %s\n' "$(since "$T_START")" "$*" >&2; }
phase() {  # phase NAME: close the running phase (if any), open NAME
    if [ -n "$PHASE_NAME" ]; then PHASES+=("$(printf '%-34s %7s s' "$PHASE_NAME" "$(since "$PHASE_T0")")"); fi
    PHASE_NAME="$1"; PHASE_T0="$(date +%s.%N)"
    [ -n "$1" ] && log "== $1"
    return 0
}
die() { log "FAIL: $*"; exit 1; }

compose() { "${COMPOSE[@]}" "$@"; }

teardown() {
    local rc=$?
    set +e
    if [ "$STACK_UP" = 1 ]; then
        compose --profile fleet logs --no-color --timestamps >"$WORK/stack.log" 2>&1
        if [ "$rc" != 0 ]; then
            log "logs of the stack (last 30 lines per service; all in $WORK/stack.log):"
            compose --profile fleet logs --no-color --tail=30 >&2
        fi
        phase "teardown (down)"
        compose --profile fleet --profile check down --remove-orphans -t 10 >"$WORK/down.log" 2>&1
        left=$(docker ps -aq --filter "label=com.docker.compose.project=$COMPOSE_PROJECT_NAME")
        if [ -n "$left" ]; then
            log "FAIL: containers left after down: $left"; docker rm -f $left >/dev/null; rc=1
        else
            log "no container left"
        fi
    fi
    if [ "${KEEP_IMAGES:-1}" = 0 ]; then docker rmi "$WAVEHIL_IMAGE" >/dev/null 2>&1; fi
    if [ -n "$STARTED_DOCKERD" ] && [ "${KEEP_DOCKERD:-0}" != 1 ]; then
        phase "stop dockerd"
        kill -TERM "$STARTED_DOCKERD" 2>/dev/null
        for _ in $(seq 60); do kill -0 "$STARTED_DOCKERD" 2>/dev/null || break; sleep 0.5; done
        kill -0 "$STARTED_DOCKERD" 2>/dev/null && { log "dockerd did not stop: killing"; kill -KILL "$STARTED_DOCKERD"; }
    fi
    phase ""
    echo
    echo "container test timings (logs in $WORK):"
    printf '  %s\n' "${PHASES[@]}"
    printf '  %-34s %7s s\n' "total" "$(since "$T_START")"
    if [ "$rc" = 0 ]; then echo "container test: PASSED"; else echo "container test: FAILED (exit $rc)"; fi
    exit "$rc"
}
trap teardown EXIT

# ------------------------------------------------------------------ 1. packages
phase "install packages"
need=()
command -v dockerd >/dev/null || need+=(docker.io)
command -v docker-compose >/dev/null || need+=(docker-compose)
command -v debootstrap >/dev/null || need+=(debootstrap)
if [ ${#need[@]} -gt 0 ]; then
    log "apt-get install ${need[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q >"$WORK/apt.log" 2>&1
    apt-get install -y -q "${need[@]}" >>"$WORK/apt.log" 2>&1 || { tail -20 "$WORK/apt.log" >&2; die "apt-get install failed"; }
fi
if command -v docker-compose >/dev/null; then
    COMPOSE=(docker-compose)
elif docker compose version >/dev/null 2>&1; then
    COMPOSE=(docker compose)
else
    die "neither docker-compose nor docker compose"
fi
log "client $(docker --version); compose: $("${COMPOSE[@]}" version --short 2>/dev/null || "${COMPOSE[@]}" version | head -1)"

# ------------------------------------------------------------------ 2. engine
phase "start dockerd"
if docker info >/dev/null 2>&1; then
    log "a Docker engine already answers"
else
    # host networking only: no docker0 bridge, no iptables rules
    dockerd --bridge=none --iptables=false >"$WORK/dockerd.log" 2>&1 &
    STARTED_DOCKERD=$!
    for _ in $(seq 120); do
        docker info >/dev/null 2>&1 && break
        kill -0 "$STARTED_DOCKERD" 2>/dev/null || { tail -20 "$WORK/dockerd.log" >&2; die "dockerd exited"; }
        sleep 0.5
    done
    docker info >/dev/null 2>&1 || { tail -20 "$WORK/dockerd.log" >&2; die "dockerd did not answer in 60 s"; }
    log "dockerd $STARTED_DOCKERD up ($(docker version -f '{{.Server.Version}}'))"
fi

# ------------------------------------------------------------------ 3. images
phase "base image"
docker/build-base-image.sh "$BASE_IMAGE"
phase "wheelhouse"
if ls docker/wheels/*.whl >/dev/null 2>&1; then
    log "docker/wheels has $(ls docker/wheels/*.whl | wc -l) wheels (delete them to refresh)"
else
    docker/build-wheelhouse.sh
fi
phase "project image"
DOCKER_BUILDKIT=0 docker build --build-arg "BASE_IMAGE=$BASE_IMAGE" -t "$WAVEHIL_IMAGE" . >"$WORK/build.log" 2>&1 \
    || { tail -30 "$WORK/build.log" >&2; die "docker build failed (log: $WORK/build.log)"; }
log "built $WAVEHIL_IMAGE: $(docker image inspect -f '{{.Size}}' "$WAVEHIL_IMAGE" | awk '{printf "%.0f MB", $1/1e6}')"

# ------------------------------------------------------------------ 4. compose file
phase "compose config"
port="${WAVEHIL_ROUTER_PORT:-7447}"
if ! python3 -c "import socket,sys; s=socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1); s.bind(('127.0.0.1', int(sys.argv[1]))); s.close()" "$port" 2>/dev/null; then
    port=$(python3 -c "import socket; s=socket.socket(); s.bind(('127.0.0.1', 0)); print(s.getsockname()[1]); s.close()")
    log "port ${WAVEHIL_ROUTER_PORT:-7447} is taken: the router uses $port"
fi
export WAVEHIL_ROUTER_PORT="$port"
compose config >"$WORK/compose.config.yml" || die "docker-compose config rejected docker-compose.yml"
services=$(compose config --services | sort | tr '\n' ' ')
for s in router netem vehicle ground check; do
    case " $services " in *" $s "*) ;; *) die "service $s missing from docker-compose.yml (have: $services)";; esac
done
grep -q "tcp/127.0.0.1:$port" "$WORK/compose.config.yml" || die "router endpoint not interpolated"
log "services: $services"

# ------------------------------------------------------------------ 5. up
phase "up (until healthy)"
profiles=()
targets=(router netem vehicle ground)
if [ "$FLEET" = 1 ]; then profiles=(--profile fleet); targets+=(netem2 vehicle2 ground2); fi
STACK_UP=1
log "delay ${WAVEHIL_DELAY_MS} ms, loss ${WAVEHIL_LOSS}, setpoints ${WAVEHIL_SETPOINTS}, router tcp/127.0.0.1:$port"
compose "${profiles[@]}" up -d "${targets[@]}" >"$WORK/up.log" 2>&1 || { cat "$WORK/up.log" >&2; die "docker-compose up failed"; }
declare -A CID
for s in "${targets[@]}"; do
    CID[$s]=$(compose ps -q "$s")
    [ -n "${CID[$s]}" ] || die "no container for $s"
done
deadline=$(( $(date +%s) + 120 ))
while :; do
    unhealthy=()
    for s in "${targets[@]}"; do
        st=$(docker inspect -f '{{.State.Status}} {{if .State.Health}}{{.State.Health.Status}}{{end}}' "${CID[$s]}")
        case "$st" in
            "running healthy") ;;
            running*) unhealthy+=("$s:${st#running }") ;;
            *) die "$s is $st" ;;
        esac
    done
    [ ${#unhealthy[@]} = 0 ] && break
    [ "$(date +%s)" -lt "$deadline" ] || die "not healthy after 120 s: ${unhealthy[*]}"
    sleep 1
done
log "healthy: ${targets[*]}"

# ------------------------------------------------------------------ 6. fly
phase "fly ${FLY_S} s"
# (light polling: the vehicle's 1 kHz loop shares these 2 cores with everything this script runs)
end=$(( $(date +%s) + FLY_S ))
while [ "$(date +%s)" -lt "$end" ]; do
    sleep $(( end - $(date +%s) < 5 ? end - $(date +%s) : 5 ))
    states=$(docker inspect -f '{{.State.Status}}' "${CID[@]}" | sort -u | tr '\n' ' ')
    [ "$states" = "running " ] || die "a service stopped during the flight (states: $states)"
done

# ------------------------------------------------------------------ 7. verdict
phase "check (one-shot container)"
verdict=$(compose run --rm -T check 2>"$WORK/check.log") || { cat "$WORK/check.log" >&2; die "vehicle 1 check failed: $verdict"; }
log "vehicle 1: $verdict"
if [ "$FLEET" = 1 ]; then
    verdict2=$(compose run --rm -T -e VEHICLE_ID=2 -e WAVEHIL_SETPOINTS="${WAVEHIL_SETPOINTS_2:-2:-1,1,-1.5,0}" check \
               2>>"$WORK/check.log") || die "vehicle 2 check failed: $verdict2"
    log "vehicle 2: $verdict2"
fi

# ------------------------------------------------------------------ 7b. a fleet: `wavehil up --vehicles N` in one container
if [ "$FLEET_UP" -gt 0 ]; then
    phase "fleet-up: ${FLEET_UP} vehicles, ${FLEET_UP_S} s (one-shot container)"
    rm -f "$WAVEHIL_RUN_DIR/fleet-summary.json"
    compose run --rm -T -e WAVEHIL_VEHICLES="$FLEET_UP" -e WAVEHIL_FLEET_DURATION_S="$FLEET_UP_S" fleet-up \
        >"$WORK/fleet-up.log" 2>&1 || { tail -n 30 "$WORK/fleet-up.log" >&2; die "fleet-up failed"; }
    fleet=$(python3 - "$WAVEHIL_RUN_DIR/fleet-summary.json" "$FLEET_UP" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
vs = s.get("vehicles", {})
print(f"fleet stable {s.get('stable')}, ledgers {s.get('ledger_holds')}; " + ", ".join(
    f"vehicle {k}: {v.get('verdict')} final {v.get('final_error_m', float('nan')):.3f} m" for k, v in vs.items()))
sys.exit(0 if s.get("stable") and s.get("ledger_holds") and len(vs) == int(sys.argv[2]) else 1)
EOF
) || die "fleet summary says: $fleet"
    log "$fleet"
fi

# ------------------------------------------------------------------ 8. stop: clean exits and summaries
phase "stop (SIGINT, clean exits)"
compose "${profiles[@]}" stop -t 10 >"$WORK/stop.log" 2>&1
for s in "${targets[@]}"; do
    code=$(docker inspect -f '{{.State.ExitCode}}' "${CID[$s]}")
    [ "$code" = 0 ] || die "$s exited with $code"
done
for f in vehicle-1 ground-1 netem-1; do
    [ -s "$WAVEHIL_RUN_DIR/$f.json" ] || die "no summary $f.json written on stop"
done
summary=$(python3 - "$WAVEHIL_RUN_DIR" <<'EOF'
import json, sys
d = sys.argv[1]
v, g, n = (json.load(open(f"{d}/{r}-1.json")) for r in ("vehicle", "ground", "netem"))
up = n.get("links", {}).get("up", {})
print(f"vehicle verdict {v.get('verdict')}, {v.get('steps')} steps, skipped {v.get('skipped_steps')}, "
      f"cpu {100 * v.get('cpu_share', 0):.0f} %; uplink sent {up.get('sent')} delivered {up.get('delivered')} "
      f"dropped {up.get('dropped')}; ground ticks {g.get('ticks')}; signed {v.get('signed')}/{g.get('signed')}, "
      f"rejected {v.get('rejected')} {g.get('rejected')}")
sys.exit(0 if v.get("verdict") == "ok" and v.get("signed") and g.get("signed") else 1)
EOF
) || die "vehicle summary says: $summary"
log "$summary"

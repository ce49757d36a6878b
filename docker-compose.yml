# wavehil in containers: one image (Dockerfile), one role per service, all on the host's
# network, every process a Zenoh client of the router.  See docs/containers.md.
#
#   docker-compose up -d                       # router, netem, vehicle, ground (in this order)
#   wavehil dashboard --zenoh-mode client --connect tcp/127.0.0.1:7447    # from the host
#   docker-compose run --rm check              # one-shot: did vehicle 1 reach its setpoint?
#   docker-compose --profile fleet up -d       # + vehicle 2 with its own netem and ground station
#   WAVEHIL_VEHICLES=4 docker-compose run --rm fleet-up   # N vehicles (ids 11…) in one `wavehil up --vehicles N`
#   docker-compose run --rm scenario           # `wavehil up` of a scenario file, through the router
#   docker-compose down
#
# Works with docker-compose 1.29 (Debian's package; needs the Compose Specification format,
# i.e. no `version:` key, for depends_on conditions and profiles) and with `docker compose` v2.
# Settings come from the environment (or a .env file beside this one): see docs/containers.md.

x-wavehil: &wavehil
  image: ${WAVEHIL_IMAGE:-wavehil:latest}
  network_mode: host          # loopback only: the router listens on 127.0.0.1
  init: false                 # wavehil is PID 1 and handles SIGINT/SIGTERM itself
  stop_signal: SIGINT
  stop_grace_period: 10s
  restart: "no"
  volumes:
    - ${WAVEHIL_CONFIG_DIR:-./docker/config}:/config:ro
    - ${WAVEHIL_RUN_DIR:-./runs/compose}:/run/wavehil

x-env: &env
  WAVEHIL_ROUTER: tcp/127.0.0.1:${WAVEHIL_ROUTER_PORT:-7447}
  VEHICLE_ID: ${VEHICLE_ID:-1}
  WAVEHIL_ZENOH_CONFIG: ${WAVEHIL_ZENOH_CONFIG:-}
  WAVEHIL_SUMMARY_DIR: /run/wavehil
  # MAVLink signing (on in every process): the key, made once with
  # `wavehil keygen --out docker/config/signing.key` (the config directory is mounted at /config)
  WAVEHIL_SIGNING_KEY_FILE: ${WAVEHIL_SIGNING_KEY_FILE:-/config/signing.key}
  WAVEHIL_ARGS: ""

x-loop-env: &loop-env
  WAVEHIL_CONTROLLER: ${WAVEHIL_CONTROLLER:-passive}
  WAVEHIL_RECEIVER: ${WAVEHIL_RECEIVER:-budget}
  WAVEHIL_PERIOD_MS: ${WAVEHIL_PERIOD_MS:-20}
  WAVEHIL_EPSILON: ${WAVEHIL_EPSILON:-}

x-link-env: &link-env
  WAVEHIL_DELAY_MS: ${WAVEHIL_DELAY_MS:-0}
  WAVEHIL_JITTER_MS: ${WAVEHIL_JITTER_MS:-0}
  WAVEHIL_LOSS: ${WAVEHIL_LOSS:-0}
  WAVEHIL_LOSS_CORR: ${WAVEHIL_LOSS_CORR:-}
  WAVEHIL_DUPLICATE: ${WAVEHIL_DUPLICATE:-}
  WAVEHIL_CORRUPT: ${WAVEHIL_CORRUPT:-}
  WAVEHIL_JITTER_DIST: ${WAVEHIL_JITTER_DIST:-}
  WAVEHIL_REORDER: ${WAVEHIL_REORDER:-}
  WAVEHIL_BLACKOUTS: ${WAVEHIL_BLACKOUTS:-}
  WAVEHIL_SEED: ${WAVEHIL_SEED:-0}

x-health: &health
  interval: 2s
  timeout: 5s
  retries: 5
  start_period: 60s           # failures while the process builds (imports, numba) do not count

services:
  router:
    <<: *wavehil
    build:
      context: .
      args:
        BASE_IMAGE: ${BASE_IMAGE:-wavehil-base:bookworm}
    command: ["router"]       # listens on $WAVEHIL_ROUTER
    environment:
      <<: *env
    healthcheck:
      <<: *health
      test: ["CMD", "wavehil-healthcheck", "router", "--quiet"]

  netem:
    <<: *wavehil
    command: ["netem"]
    cap_add: [SYS_NICE]
    cpu_rt_runtime: "${WAVEHIL_NETEM_RT:-0ms}"
    environment:
      <<: [*env, *link-env]
    depends_on:
      router:
        condition: service_healthy
    healthcheck:
      <<: *health
      test: ["CMD", "wavehil-healthcheck", "netem", "--quiet"]

  vehicle:
    <<: *wavehil
    command: ["vehicle"]
    cap_add: [SYS_NICE]       # lets the 1 kHz loop ask for SCHED_FIFO (best effort; else nice -5)
    # SCHED_FIFO in a container also needs a real-time budget: dockerd --cpu-rt-runtime=900000 and
    # WAVEHIL_VEHICLE_RT=300ms (per 1 s period); 0ms = none (works with any engine)
    cpu_rt_runtime: "${WAVEHIL_VEHICLE_RT:-0ms}"
    environment:
      <<: [*env, *loop-env]
    depends_on:
      netem:
        condition: service_healthy
    healthcheck:
      <<: *health
      test: ["CMD", "wavehil-healthcheck", "vehicle", "--quiet"]

  ground:
    <<: *wavehil
    command: ["ground"]
    environment:
      <<: [*env, *loop-env]
      WAVEHIL_SETPOINTS: ${WAVEHIL_SETPOINTS:-2:1,0.5,-2,0}
    depends_on:
      netem:
        condition: service_healthy
    healthcheck:
      <<: *health
      test: ["CMD", "wavehil-healthcheck", "ground", "--quiet"]

  # ---------------------------------------------------------------- one-shot / optional services
  check:                      # docker-compose run --rm check: exit 0 if vehicle 1 holds its setpoint
    <<: *wavehil
    profiles: ["check"]
    entrypoint: ["wavehil-verdict"]
    command: ["--tolerance", "${WAVEHIL_TOLERANCE_M:-0.3}", "--window", "3", "--timeout", "${WAVEHIL_CHECK_TIMEOUT_S:-30}"]
    environment:
      <<: *env
      WAVEHIL_SETPOINTS: ${WAVEHIL_SETPOINTS:-2:1,0.5,-2,0}
    depends_on:
      vehicle:
        condition: service_healthy
      ground:
        condition: service_healthy

  dashboard:                  # docker-compose run --rm dashboard (a terminal UI: needs a tty)
    <<: *wavehil
    profiles: ["dashboard"]
    tty: true
    stdin_open: true
    command: ["dashboard"]
    environment:
      <<: *env
      TERM: ${TERM:-xterm-256color}
    depends_on:
      router:
        condition: service_healthy

  scenario:                   # docker-compose run --rm scenario: `wavehil up` of a scenario file
    <<: *wavehil
    profiles: ["scenario"]
    command: ["up", "--headless", "/scenarios/${WAVEHIL_SCENARIO:-delay_250ms.toml}"]
    volumes:
      - ${WAVEHIL_SCENARIO_DIR:-./scenarios}:/scenarios:ro
      - ${WAVEHIL_RUN_DIR:-./runs/compose}:/run/wavehil
    environment:
      <<: *env
      VEHICLE_ID: ${WAVEHIL_SCENARIO_VEHICLE_ID:-9}   # its own vehicle id: no clash with the stack above
    depends_on:
      router:
        condition: service_healthy

  fleet-up:                   # docker-compose run --rm fleet-up: N vehicles (`wavehil up --vehicles N`) through the router
    <<: *wavehil
    profiles: ["fleet-up"]
    cap_add: [SYS_NICE]
    command: ["up", "--headless", "--duration", "${WAVEHIL_FLEET_DURATION_S:-30}", "--json", "/run/wavehil/fleet-summary.json"]
    environment:
      <<: [*env, *loop-env, *link-env]
      # ids from 11 on: each vehicle its own key space wavehil/<id>/…, no clash with the stack above
      VEHICLE_ID: ${WAVEHIL_FLEET_FIRST_ID:-11}
      WAVEHIL_VEHICLES: ${WAVEHIL_VEHICLES:-4}
      WAVEHIL_SPACING: ${WAVEHIL_SPACING:-2}
      WAVEHIL_SETPOINTS: ${WAVEHIL_SETPOINTS:-2:1,0.5,-2,0}
    depends_on:
      router:
        condition: service_healthy

  # a second vehicle with its own shim and ground station (key space wavehil/2/…)
  netem2:
    <<: *wavehil
    profiles: ["fleet"]
    command: ["netem"]
    cap_add: [SYS_NICE]
    cpu_rt_runtime: "${WAVEHIL_NETEM_RT:-0ms}"
    environment:
      <<: [*env, *link-env]
      VEHICLE_ID: "2"
    depends_on:
      router:
        condition: service_healthy
    healthcheck:
      <<: *health
      test: ["CMD", "wavehil-healthcheck", "netem", "--quiet"]

  vehicle2:
    <<: *wavehil
    profiles: ["fleet"]
    command: ["vehicle"]
    cap_add: [SYS_NICE]
    cpu_rt_runtime: "${WAVEHIL_VEHICLE_RT:-0ms}"
    environment:
      <<: [*env, *loop-env]
      VEHICLE_ID: "2"
    depends_on:
      netem2:
        condition: service_healthy
    healthcheck:
      <<: *health
      test: ["CMD", "wavehil-healthcheck", "vehicle", "--quiet"]

  ground2:
    <<: *wavehil
    profiles: ["fleet"]
    command: ["ground"]
    environment:
      <<: [*env, *loop-env]
      VEHICLE_ID: "2"
      WAVEHIL_SETPOINTS: ${WAVEHIL_SETPOINTS_2:-2:-1,1,-1.5,0}
    depends_on:
      netem2:
        condition: service_healthy
    healthcheck:
      <<: *health
      test: ["CMD", "wavehil-healthcheck", "ground", "--quiet"]

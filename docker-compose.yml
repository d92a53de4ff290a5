# railvbi as containers: a distributed train-bridge run over one Zenoh router.
#
#   router     railvbi service router: the Zenoh router every other service connects to
#   interface  coordinator and recorder: writes ./out/histories.csv, summary.json, run.mcap
#   bridge     the bridge
#   vehicle    one container per vehicle with DOFs (VEHICLES replicas, all identical: the
#              interface assigns the slots as they join)
#
# Run (from the repository root):
#
#   mkdir -p out
#   docker compose up --build --abort-on-container-exit --exit-code-from interface \
#       --attach-dependencies interface
#   docker compose down
#
# The final `interface` argument matters. The interface depends on every other service, so they
# all start with it, but compose then watches only the interface. Without that argument,
# --abort-on-container-exit stops the whole stack when the first container exits, even with 0.
# The bridge and the vehicles finish a fraction of a second before the interface has written
# histories.csv and summary.json, so the interface would be interrupted in the middle of them.
# The exit status is that of the interface: 0 finished, 1 run failed, 2 bad input.
#
# Another scenario, or more vehicles (VEHICLES must equal the number of vehicles with DOFs in
# the scenario; a scenario file is read from ./scenarios, mounted at /app/scenarios):
#
#   VEHICLES=8 SCENARIO=scenarios/my-8-coach-train.toml RUN_ID=eight \
#       docker compose up --abort-on-container-exit --exit-code-from interface interface
#   VEHICLES=1 SCENARIO=scenarios/yang-yau-sprung-mass.toml \
#       docker compose up --abort-on-container-exit --exit-code-from interface interface
#
# Every variable and its default: deploy/compose.env.example (copy it to .env to change them).
# On Linux the interface runs as uid:gid 1000:1000 and needs write access to ./out. Set
# RAILVBI_UID=$(id -u) RAILVBI_GID=$(id -g) if you are another user. Create ./out before the run:
# if docker creates it, root owns it.
#
# Ctrl-C: compose sends SIGINT to the interface (stop_signal). The interface then aborts the
# run, finalizes run.mcap and exits 130, well within stop_grace_period. The other services stop
# on SIGTERM.

x-railvbi: &railvbi
  build: .
  image: railvbi:latest
  restart: "no"
  volumes:
    - ./scenarios:/app/scenarios:ro
  depends_on:
    router:
      condition: service_healthy

services:
  router:
    build: .
    image: railvbi:latest
    restart: "no"
    command: ["service", "router", "--listen", "tcp/0.0.0.0:7447"]
    ports:
      - "127.0.0.1:${ROUTER_PORT:-7447}:7447"
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - import socket; socket.create_connection(('127.0.0.1', 7447), timeout=2).close()
      interval: 2s
      timeout: 5s
      retries: 15
      start_period: 10s

  interface:
    <<: *railvbi
    command:
      - service
      - interface
      - --scenario
      - "${SCENARIO:-scenarios/ice3-train-two-span-psd.toml}"
      - --run-id
      - "${RUN_ID:-compose}"
      - --mode
      - client
      - --connect
      - tcp/router:7447
      - --config
      - /app/deploy/zenoh-client.json5
      - --join-timeout
      - "${JOIN_TIMEOUT:-60}"
      - --step-timeout
      - "${STEP_TIMEOUT:-10}"
      - --out
      - /out
    user: "${RAILVBI_UID:-1000}:${RAILVBI_GID:-1000}"
    volumes:
      - ./scenarios:/app/scenarios:ro
      - ./out:/out
    stop_signal: SIGINT
    stop_grace_period: 30s
    depends_on:
      router:
        condition: service_healthy
      bridge:
        condition: service_started
      vehicle:
        condition: service_started

  bridge:
    <<: *railvbi
    command:
      - service
      - bridge
      - --scenario
      - "${SCENARIO:-scenarios/ice3-train-two-span-psd.toml}"
      - --run-id
      - "${RUN_ID:-compose}"
      - --mode
      - client
      - --connect
      - tcp/router:7447
      - --config
      - /app/deploy/zenoh-client.json5
      - --join-timeout
      - "${JOIN_TIMEOUT:-60}"
      - --step-timeout
      - "${STEP_TIMEOUT:-10}"

  vehicle:
    <<: *railvbi
    command:
      - service
      - vehicle
      - --scenario
      - "${SCENARIO:-scenarios/ice3-train-two-span-psd.toml}"
      - --run-id
      - "${RUN_ID:-compose}"
      - --mode
      - client
      - --connect
      - tcp/router:7447
      - --config
      - /app/deploy/zenoh-client.json5
      - --join-timeout
      - "${JOIN_TIMEOUT:-60}"
      - --step-timeout
      - "${STEP_TIMEOUT:-10}"
    deploy:
      replicas: ${VEHICLES:-4}

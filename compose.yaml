# robovie-stab on the lab PC: `docker compose up -d` (simulated robot, the default profile
# from .env) or `COMPOSE_PROFILES=robot docker compose up -d` (the real Robovie-X on USB).
# Nothing has to run before the first start: `secrets-init` writes every identity's
# credentials into the `secrets` volume when they are missing (kept afterwards) and hands
# each service only its own; the Zenoh router authenticates every client and enforces the
# access control from the first start (docs/security.md). Recordings go to the volume
# `recordings`. README.md, "Docker", has the whole walk-through; scripts/compose-check runs it.
#
# Variables (all optional):
#   ROBOVIE_BASE_IMAGE       base of the project's image (default python:3.11-slim)
#   ROBOVIE_ZENOH_IMAGE      the router's image (default eclipse/zenoh, pinned to the
#                            eclipse-zenoh version in pyproject.toml); robovie-stab:0.1.0 runs
#                            the same config with `robovie router` when set with:
#   ROBOVIE_ZENOH_ENTRYPOINT "robovie router" for the project's image (default: eclipse/zenoh's)
#   ROBOVIE_ZENOH_PUBLISH    where the router's 7447 is published on the host ([IP:]PORT, default 7447)
#   ROBOVIE_USB_BUS          the host's USB bus for the robot profile's bridge (default /dev/bus/usb)
name: robovie-stab

x-image: &image
  image: robovie-stab:0.1.0
  pull_policy: never     # built here from services/Dockerfile, never pulled
  init: true

x-service: &service
  <<: *image
  restart: unless-stopped
  depends_on:
    secrets-init: {condition: service_completed_successfully}
    zenoh-router: {condition: service_started}
  environment:
    PYTHONUNBUFFERED: "1"
    ROBOVIE_ZENOH_SECURE: "1"
    ROBOVIE_ZENOH_CREDENTIALS: /var/lib/robovie/identity/credentials.json   # its own volume below
  # healthy = the service answers its status query through the router (robovie status
  # exits 1 when nobody answers); a bridge without a robot answers "disconnected": healthy.
  healthcheck: &health
    interval: 15s
    timeout: 20s
    retries: 4
    start_period: 60s

services:
  # The project's image, built once; writes the credentials (missing ones only: re-running
  # keeps every password) and copies each identity's file into that identity's own volume.
  secrets-init:
    <<: *image
    build:
      context: .
      dockerfile: services/Dockerfile
      args:
        ROBOVIE_BASE_IMAGE: ${ROBOVIE_BASE_IMAGE:-python:3.11-slim}
    restart: on-failure
    labels: {robovie.role: secrets}
    command:
      - sh
      - -ec
      - |
        robovie secrets init --dir /secrets
        for id in usb-bridge fusion slope-estimator corrector recorder sim; do
          install -m 600 /secrets/$$id.json /identity/$$id/credentials.json
        done
        install -m 600 /secrets/router-dictionary.txt /identity/router/router-dictionary.txt
    volumes:
      - secrets:/secrets
      - id-router:/identity/router
      - id-usb-bridge:/identity/usb-bridge
      - id-fusion:/identity/fusion
      - id-slope-estimator:/identity/slope-estimator
      - id-corrector:/identity/corrector
      - id-recorder:/identity/recorder
      - id-sim:/identity/sim

  zenoh-router:
    # Pinned to the version of the eclipse-zenoh Python package in pyproject.toml.
    image: ${ROBOVIE_ZENOH_IMAGE:-eclipse/zenoh:1.10.2}
    entrypoint: ${ROBOVIE_ZENOH_ENTRYPOINT:-/entrypoint.sh}
    init: true
    restart: unless-stopped
    labels: {robovie.role: router}
    depends_on:
      secrets-init: {condition: service_completed_successfully}
    command: ["--config", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro
      - id-router:/var/lib/robovie/router:ro
    ports:
      - "${ROBOVIE_ZENOH_PUBLISH:-7447}:7447"

  sim:
    <<: *service
    profiles: [sim]
    labels: {robovie.role: simulator}
    command: ["robovie", "sim", "--socket", "/run/robovie/sim.sock", "--connect", "tcp/zenoh-router:7447"]
    healthcheck:
      <<: *health
      test: ["CMD", "robovie", "status", "sim", "--json", "--timeout", "5", "--connect", "tcp/zenoh-router:7447"]
    volumes:
      - id-sim:/var/lib/robovie/identity:ro
      - sim-socket:/run/robovie

  usb-bridge-sim:
    <<: *service
    profiles: [sim]
    labels: {robovie.service: usb-bridge}
    depends_on:
      secrets-init: {condition: service_completed_successfully}
      zenoh-router: {condition: service_started}
      sim: {condition: service_started}
    command: ["python", "/opt/robovie/share/robovie-stab/services/usb-bridge/main.py",
              "--connect", "tcp/zenoh-router:7447",
              "--set", "usb.backend=\"sim\"", "--set", "usb.sim_socket=\"/run/robovie/sim.sock\""]
    healthcheck:
      <<: *health
      test: ["CMD", "robovie", "status", "usb-bridge", "--json", "--timeout", "5", "--connect", "tcp/zenoh-router:7447"]
    volumes:
      - id-usb-bridge:/var/lib/robovie/identity:ro
      - sim-socket:/run/robovie

  usb-bridge:
    <<: *service
    profiles: [robot]
    labels: {robovie.service: usb-bridge}
    command: ["python", "/opt/robovie/share/robovie-stab/services/usb-bridge/main.py",
              "--connect", "tcp/zenoh-router:7447", "--set", "usb.backend=\"libusb\""]
    healthcheck:
      <<: *health
      test: ["CMD", "robovie", "status", "usb-bridge", "--json", "--timeout", "5", "--connect", "tcp/zenoh-router:7447"]
    volumes:
      - id-usb-bridge:/var/lib/robovie/identity:ro
    devices:
      - ${ROBOVIE_USB_BUS:-/dev/bus/usb}:/dev/bus/usb   # the only container that sees the robot

  fusion:
    <<: *service
    labels: {robovie.service: fusion}
    command: ["python", "/opt/robovie/share/robovie-stab/services/fusion/main.py",
              "--connect", "tcp/zenoh-router:7447"]
    healthcheck:
      <<: *health
      test: ["CMD", "robovie", "status", "fusion", "--json", "--timeout", "5", "--connect", "tcp/zenoh-router:7447"]
    volumes:
      - id-fusion:/var/lib/robovie/identity:ro

  slope-estimator:
    <<: *service
    labels: {robovie.service: slope-estimator}
    command: ["python", "/opt/robovie/share/robovie-stab/services/slope-estimator/main.py",
              "--connect", "tcp/zenoh-router:7447"]
    healthcheck:
      <<: *health
      test: ["CMD", "robovie", "status", "slope-estimator", "--json", "--timeout", "5", "--connect", "tcp/zenoh-router:7447"]
    volumes:
      - id-slope-estimator:/var/lib/robovie/identity:ro

  corrector:
    <<: *service
    labels: {robovie.service: corrector}
    command: ["python", "/opt/robovie/share/robovie-stab/services/corrector/main.py",
              "--connect", "tcp/zenoh-router:7447"]
    healthcheck:
      <<: *health
      test: ["CMD", "robovie", "status", "corrector", "--json", "--timeout", "5", "--connect", "tcp/zenoh-router:7447"]
    volumes:
      - id-corrector:/var/lib/robovie/identity:ro

  # Records from the first start into the volume `recordings`, whatever `robovie up` does
  # by default: dataset capture is what the lab PC is for (issue 16, point 5).
  recorder:
    <<: *service
    labels: {robovie.service: recorder}
    command: ["python", "/opt/robovie/share/robovie-stab/services/recorder/main.py",
              "--connect", "tcp/zenoh-router:7447", "--set", "recorder.directory=\"/recordings\""]
    healthcheck:
      <<: *health
      test: ["CMD", "robovie", "status", "recorder", "--json", "--timeout", "5", "--connect", "tcp/zenoh-router:7447"]
    volumes:
      - id-recorder:/var/lib/robovie/identity:ro
      - recordings:/recordings

volumes:
  recordings:       # the MCAP files (README: how to copy them out)
  sim-socket:
  secrets:          # every identity's credentials (tools' too) and the router's dictionary
  id-router:        # one volume per identity: a service sees only its own password
  id-usb-bridge:
  id-fusion:
  id-slope-estimator:
  id-corrector:
  id-recorder:
  id-sim:

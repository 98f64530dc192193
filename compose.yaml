# robovie-stab on the lab PC: `docker compose up` (simulated robot, the default profile
# from .env) or `COMPOSE_PROFILES=robot docker compose up` (the real Robovie-X on USB).
# A Zenoh router joins the services; every service is a client of it, authenticated with
# its own credentials, and the router enforces the access control (docs/security.md):
# run `robovie secrets init` once on the host (ROBOVIE_SECRETS_DIR moves the directory).
name: robovie-stab

x-service: &service
  build:
    context: .
    dockerfile: services/Dockerfile
  image: robovie-stab:0.1.0
  init: true
  restart: unless-stopped
  depends_on: [zenoh-router]
  environment:
    ROBOVIE_SERVICES_DIR: /app/services
    ROBOVIE_ZENOH_SECURE: "1"
    ROBOVIE_ZENOH_CREDENTIALS: /run/secrets/credentials   # each service mounts its own below

services:
  zenoh-router:
    # Pinned to the version of the eclipse-zenoh Python package in pyproject.toml.
    image: eclipse/zenoh:1.10.2
    init: true
    restart: unless-stopped
    command: ["--config", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro
    secrets: [zenoh-dictionary]
    ports:
      - "7447:7447"

  sim:
    <<: *service
    profiles: [sim]
    labels: {robovie.role: simulator}
    command: ["robovie", "sim", "--socket", "/run/robovie/sim.sock", "--connect", "tcp/zenoh-router:7447"]
    secrets: [{source: sim, target: credentials}]
    volumes:
      - sim-socket:/run/robovie

  usb-bridge-sim:
    <<: *service
    profiles: [sim]
    labels: {robovie.service: usb-bridge}
    secrets: [{source: usb-bridge, target: credentials}]
    depends_on: [zenoh-router, sim]
    command: ["python", "/app/services/usb-bridge/main.py", "--connect", "tcp/zenoh-router:7447",
              "--set", "usb.backend=\"sim\"", "--set", "usb.sim_socket=\"/run/robovie/sim.sock\""]
    volumes:
      - sim-socket:/run/robovie

  usb-bridge:
    <<: *service
    profiles: [robot]
    labels: {robovie.service: usb-bridge}
    secrets: [{source: usb-bridge, target: credentials}]
    command: ["python", "/app/services/usb-bridge/main.py", "--connect", "tcp/zenoh-router:7447"]
    devices:
      - /dev/bus/usb:/dev/bus/usb   # the only container that sees the robot

  fusion:
    <<: *service
    labels: {robovie.service: fusion}
    secrets: [{source: fusion, target: credentials}]
    command: ["python", "/app/services/fusion/main.py", "--connect", "tcp/zenoh-router:7447"]

  slope-estimator:
    <<: *service
    labels: {robovie.service: slope-estimator}
    secrets: [{source: slope-estimator, target: credentials}]
    command: ["python", "/app/services/slope-estimator/main.py", "--connect", "tcp/zenoh-router:7447"]

  corrector:
    <<: *service
    labels: {robovie.service: corrector}
    secrets: [{source: corrector, target: credentials}]
    command: ["python", "/app/services/corrector/main.py", "--connect", "tcp/zenoh-router:7447"]

  recorder:
    <<: *service
    labels: {robovie.service: recorder}
    secrets: [{source: recorder, target: credentials}]
    command: ["python", "/app/services/recorder/main.py", "--connect", "tcp/zenoh-router:7447", "--set", "recorder.directory=\"/recordings\""]
    volumes:
      - recordings:/recordings

volumes:
  recordings:
  sim-socket:

# Credentials from `robovie secrets init` (files 0600 outside the repo), one per identity.
secrets:
  zenoh-dictionary: {file: "${ROBOVIE_SECRETS_DIR:-${HOME}/.config/robovie/secrets}/router-dictionary.txt"}
  sim: {file: "${ROBOVIE_SECRETS_DIR:-${HOME}/.config/robovie/secrets}/sim.json"}
  usb-bridge: {file: "${ROBOVIE_SECRETS_DIR:-${HOME}/.config/robovie/secrets}/usb-bridge.json"}
  fusion: {file: "${ROBOVIE_SECRETS_DIR:-${HOME}/.config/robovie/secrets}/fusion.json"}
  slope-estimator: {file: "${ROBOVIE_SECRETS_DIR:-${HOME}/.config/robovie/secrets}/slope-estimator.json"}
  corrector: {file: "${ROBOVIE_SECRETS_DIR:-${HOME}/.config/robovie/secrets}/corrector.json"}
  recorder: {file: "${ROBOVIE_SECRETS_DIR:-${HOME}/.config/robovie/secrets}/recorder.json"}

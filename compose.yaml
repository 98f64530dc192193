# robovie-stab on the lab PC: `docker compose up` (simulated robot, the default profile
# from .env) or `COMPOSE_PROFILES=robot docker compose up` (the real Robovie-X on USB).
# A Zenoh router joins the services; every service is a client of it.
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

services:
  zenoh-router:
    # Pinned to the version of the eclipse-zenoh Python package in pyproject.toml.
    image: eclipse/zenoh:1.10.2
    init: true
    restart: unless-stopped
    command: ["--config", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "7447:7447"

  sim:
    <<: *service
    profiles: [sim]
    labels: {robovie.role: simulator}
    command: ["robovie", "sim", "--socket", "/run/robovie/sim.sock", "--connect", "tcp/zenoh-router:7447"]
    volumes:
      - sim-socket:/run/robovie

  usb-bridge-sim:
    <<: *service
    profiles: [sim]
    labels: {robovie.service: usb-bridge}
    depends_on: [zenoh-router, sim]
    command: ["python", "/app/services/usb-bridge/main.py", "--config", "/etc/robovie/usb-bridge.toml",
              "--connect", "tcp/zenoh-router:7447",
              "--set", "usb.backend=\"sim\"", "--set", "usb.sim_socket=\"/run/robovie/sim.sock\""]
    volumes:
      - ./services/usb-bridge/config.toml:/etc/robovie/usb-bridge.toml:ro
      - sim-socket:/run/robovie

  usb-bridge:
    <<: *service
    profiles: [robot]
    labels: {robovie.service: usb-bridge}
    command: ["python", "/app/services/usb-bridge/main.py", "--config", "/etc/robovie/usb-bridge.toml",
              "--connect", "tcp/zenoh-router:7447"]
    volumes:
      - ./services/usb-bridge/config.toml:/etc/robovie/usb-bridge.toml:ro
    devices:
      - /dev/bus/usb:/dev/bus/usb   # the only container that sees the robot

  fusion:
    <<: *service
    labels: {robovie.service: fusion}
    command: ["python", "/app/services/fusion/main.py", "--config", "/etc/robovie/fusion.toml",
              "--connect", "tcp/zenoh-router:7447"]
    volumes:
      - ./services/fusion/config.toml:/etc/robovie/fusion.toml:ro

  slope-estimator:
    <<: *service
    labels: {robovie.service: slope-estimator}
    command: ["python", "/app/services/slope-estimator/main.py", "--config", "/etc/robovie/slope-estimator.toml",
              "--connect", "tcp/zenoh-router:7447"]
    volumes:
      - ./services/slope-estimator/config.toml:/etc/robovie/slope-estimator.toml:ro

  corrector:
    <<: *service
    labels: {robovie.service: corrector}
    command: ["python", "/app/services/corrector/main.py", "--config", "/etc/robovie/corrector.toml",
              "--connect", "tcp/zenoh-router:7447"]
    volumes:
      - ./services/corrector/config.toml:/etc/robovie/corrector.toml:ro

  recorder:
    <<: *service
    labels: {robovie.service: recorder}
    command: ["python", "/app/services/recorder/main.py", "--config", "/etc/robovie/recorder.toml",
              "--connect", "tcp/zenoh-router:7447", "--set", "recorder.directory=\"/recordings\""]
    volumes:
      - ./services/recorder/config.toml:/etc/robovie/recorder.toml:ro
      - recordings:/recordings

volumes:
  recordings:
  sim-socket:

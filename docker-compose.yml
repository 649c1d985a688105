# FOAM with docker compose. Build once, then run a profile:
#
#   docker compose build
#   docker compose up                            # the simulated mission (profile sim, from .env)
#   COMPOSE_PROFILES=vehicle docker compose up   # the real vehicle: camera, RPLIDAR, Pixhawk
#
# Every service is the same image with another command; they find each other through
# the Zenoh router (tcp/zenoh:7447). Clients fail fast when the router is down, so each
# waits for it to be healthy, and restarts on failure. tests/integration/test_deploy.py
# parses this file and runs each command locally (no Docker engine on the CI machines);
# `make compose-test` builds the images and flies the sim profile on a real engine.
# The project's name (foam) is in .env, which Compose v2 and Debian's docker-compose 1.29
# both read; a top-level `name:` would be refused by 1.29.
x-foam: &foam
  image: foam:sim
  build:
    context: .
    dockerfile: deploy/docker/Dockerfile
    args:
      EXTRAS: sim,view
  restart: on-failure
  stop_signal: SIGTERM
  stop_grace_period: 10s
  init: true
  depends_on:
    zenoh:
      condition: service_healthy
  volumes:
    - ./deploy/config:/etc/foam:ro

x-env: &env
  FOAM_ZENOH_MODE: client
  FOAM_ZENOH_CONNECT: tcp/zenoh:7447
  FOAM_VEHICLE_ID: uav1

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    command: ["--config", "/etc/zenoh/router.json5"]
    ports:
      - "7447:7447"
    volumes:
      - ./deploy/zenoh:/etc/zenoh:ro
    restart: on-failure
    healthcheck:
      # the router's REST plugin (router.json5) answers for its own admin space
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/local/router"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 5s

  planner:
    <<: *foam
    command: ["foam-planner", "--config", "/etc/foam/sim.toml"]
    environment:
      <<: *env
      FOAM_SERVICE: planner

  # ------------------------------------------------ the simulated mission (profile sim)

  sim:
    <<: *foam
    profiles: [sim]
    command: ["foam-sim", "--config", "/etc/foam/sim.toml", "--realtime",
              "--autopilot", "px4", "--mavlink", "udpout:mavlink:14550"]
    environment:
      <<: *env
      FOAM_SERVICE: sim

  camera:
    <<: *foam
    profiles: [sim]
    command: ["foam-camera", "--config", "/etc/foam/sim.toml"]
    environment:
      <<: *env
      FOAM_SERVICE: camera

  lidar:
    <<: *foam
    profiles: [sim]
    command: ["foam-lidar", "--config", "/etc/foam/sim.toml"]
    environment:
      <<: *env
      FOAM_SERVICE: lidar

  mavlink:
    <<: *foam
    profiles: [sim]
    command: ["foam-mavlink", "--config", "/etc/foam/sim.toml",
              "--connection", "udpin:0.0.0.0:14550"]
    environment:
      <<: *env
      FOAM_SERVICE: mavlink

  # ------------------------------------------------ seeing and recording (profile record)
  # COMPOSE_PROFILES=sim,record docker compose up: every message to runs/recordings/ and the
  # live Foxglove view on ws://localhost:8765 (layout: deploy/foxglove/foam.json)

  record:
    <<: *foam
    profiles: [record]
    command: ["foam-record", "--config", "/etc/foam/sim.toml", "--view",
              "--set", "record.host=0.0.0.0", "--out", "/recordings/{time}.mcap"]
    ports:
      - "8765:8765"
    volumes:
      - ./deploy/config:/etc/foam:ro
      - ./runs/recordings:/recordings
    environment:
      <<: *env
      FOAM_SERVICE: record

  # ------------------------------------------------ ROS 2 (profile ros)
  # COMPOSE_PROFILES=sim,ros docker compose up: scan, image, odometry and command as ROS 2
  # topics for rmw_zenoh nodes on the same router (docs/observability.md)

  ros:
    <<: *foam
    profiles: [ros]
    command: ["foam-ros", "--config", "/etc/foam/sim.toml"]
    environment:
      <<: *env
      FOAM_SERVICE: ros

  # ------------------------------------------------ the real vehicle (profile vehicle)

  camera-vehicle:
    <<: *foam
    image: foam:latest
    build:
      context: .
      dockerfile: deploy/docker/Dockerfile
    profiles: [vehicle]
    command: ["foam-camera", "--config", "/etc/foam/vehicle.toml", "--source", "/dev/video0"]
    devices:
      - /dev/video0:/dev/video0
    environment:
      <<: *env
      FOAM_SERVICE: camera

  lidar-vehicle:
    <<: *foam
    image: foam:latest
    build:
      context: .
      dockerfile: deploy/docker/Dockerfile
    profiles: [vehicle]
    command: ["foam-lidar", "--config", "/etc/foam/vehicle.toml",
              "--source", "serial:/dev/rplidar", "--baud", "256000"]
    devices:
      - /dev/ttyUSB0:/dev/rplidar
    environment:
      <<: *env
      FOAM_SERVICE: lidar

  mavlink-vehicle:
    <<: *foam
    image: foam:latest
    build:
      context: .
      dockerfile: deploy/docker/Dockerfile
    profiles: [vehicle]
    command: ["foam-mavlink", "--config", "/etc/foam/vehicle.toml",
              "--connection", "/dev/ttyTHS1", "--baud", "921600"]
    devices:
      - /dev/ttyTHS1:/dev/ttyTHS1
    environment:
      <<: *env
      FOAM_SERVICE: mavlink

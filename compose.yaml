# The stack in containers: one service per process of the process table (schemas/processes.py),
# with its module, profiles, restart policy, router user and secret; tests/test_dataflow.py fails
# where this file drifts from that table.
#   docker compose --profile sim up        the whole stack in simulation on one host
#   python -m runtime.launcher up --profile sim   the same processes, from the table, locally (no Docker)
# In containers every service is a Zenoh client of the zenoh-router service (usrpwd + ACL,
# config/router/); as local processes they are peers on loopback and the launcher drops the
# LOADER_ZENOH_* settings below. Profiles: sim (the pybullet plant stands in for the crane),
# view (the viz service's tf and markers, and the Foxglove bridge), ros2 (the ROS 2 bridge: rmw_zenoh topics).
name: logloader

x-loader-service: &loader-service
  build: .
  image: logloader:latest
  restart: unless-stopped
  working_dir: /app
  depends_on:
    zenoh-router:
      condition: service_started
  environment: &loader-env
    LOADER_CONFIG: config/sim.toml
    LOADER_ZENOH_MODE: client
    LOADER_ZENOH_CONNECT: tcp/zenoh-router:7447
  healthcheck: &loader-health
    interval: 10s
    timeout: 5s
    retries: 3
    start_period: 30s

services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    command: ["-c", "/router/router.json5"]
    ports: ["7447:7447"]
    volumes:
      - ./config/router/router.json5:/router/router.json5:ro
      - ./config/router/credentials.txt:/router/credentials.txt:ro  # written by make-secrets.sh
    x-local: {skip: true}  # local processes are peers; runtime.router stands in for tests

  plant:
    <<: *loader-service
    profiles: ["sim"]
    command: ["python", "-m", "sim.plant", "--config", "config/sim.toml"]
    environment:
      <<: *loader-env
      LOADER_ZENOH_USER: plant
      LOADER_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_plant
    secrets: [zenoh_plant]
    healthcheck: {<<: *loader-health, test: ["CMD", "python", "-m", "runtime.health", "plant"]}

  can_bridge:
    <<: *loader-service
    command: ["python", "-m", "services.can_bridge", "--config", "config/sim.toml"]
    environment:
      <<: *loader-env
      LOADER_ZENOH_USER: can_bridge
      LOADER_ZENOH_CONNECT: tcp/127.0.0.1:7447  # host network: the router's published port
      LOADER_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_can_bridge
    secrets: [zenoh_can_bridge]
    healthcheck: {<<: *loader-health, test: ["CMD", "python", "-m", "runtime.health", "can_bridge"]}
    network_mode: host  # CAN: socketcan on the crane computer, udp multicast in simulation

  perception:
    <<: *loader-service
    command: ["python", "-m", "services.perception", "--config", "config/sim.toml"]
    environment:
      <<: *loader-env
      LOADER_ZENOH_USER: perception
      LOADER_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_perception
    secrets: [zenoh_perception]
    healthcheck: {<<: *loader-health, test: ["CMD", "python", "-m", "runtime.health", "perception"]}

  clustering:
    <<: *loader-service
    command: ["python", "-m", "services.clustering", "--config", "config/sim.toml"]
    environment:
      <<: *loader-env
      LOADER_ZENOH_USER: clustering
      LOADER_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_clustering
    secrets: [zenoh_clustering]
    healthcheck: {<<: *loader-health, test: ["CMD", "python", "-m", "runtime.health", "clustering"]}

  rendering:
    <<: *loader-service
    command: ["python", "-m", "services.rendering", "--config", "config/sim.toml"]
    environment:
      <<: *loader-env
      LOADER_ZENOH_USER: rendering
      LOADER_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_rendering
    secrets: [zenoh_rendering]
    healthcheck: {<<: *loader-health, test: ["CMD", "python", "-m", "runtime.health", "rendering"]}

  grasp:
    <<: *loader-service
    command: ["python", "-m", "services.grasp", "--config", "config/sim.toml"]
    environment:
      <<: *loader-env
      LOADER_ZENOH_USER: grasp
      LOADER_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_grasp
    secrets: [zenoh_grasp]
    healthcheck: {<<: *loader-health, test: ["CMD", "python", "-m", "runtime.health", "grasp"]}

  trajectory:
    <<: *loader-service
    command: ["python", "-m", "services.trajectory", "--config", "config/sim.toml"]
    environment:
      <<: *loader-env
      LOADER_ZENOH_USER: trajectory
      LOADER_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_trajectory
    secrets: [zenoh_trajectory]
    healthcheck: {<<: *loader-health, test: ["CMD", "python", "-m", "runtime.health", "trajectory"]}

  counting:
    <<: *loader-service
    command: ["python", "-m", "services.counting", "--config", "config/sim.toml"]
    environment:
      <<: *loader-env
      LOADER_ZENOH_USER: counting
      LOADER_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_counting
    secrets: [zenoh_counting]
    healthcheck: {<<: *loader-health, test: ["CMD", "python", "-m", "runtime.health", "counting"]}

  coordinator:
    <<: *loader-service
    command: ["python", "-m", "services.coordinator", "--config", "config/sim.toml"]
    environment:
      <<: *loader-env
      LOADER_ZENOH_USER: coordinator
      LOADER_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_coordinator
    secrets: [zenoh_coordinator]
    healthcheck: {<<: *loader-health, test: ["CMD", "python", "-m", "runtime.health", "coordinator"]}

  recorder:
    <<: *loader-service
    command: ["python", "-m", "services.recorder", "--config", "config/sim.toml"]
    environment:
      <<: *loader-env
      LOADER_ZENOH_USER: recorder
      LOADER_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_recorder
    secrets: [zenoh_recorder]
    healthcheck: {<<: *loader-health, test: ["CMD", "python", "-m", "runtime.health", "recorder"]}
    volumes: ["./out/recordings:/app/out/recordings"]

  viz:
    <<: *loader-service
    profiles: ["view"]
    command: ["python", "-m", "services.viz", "--config", "config/sim.toml"]
    environment:
      <<: *loader-env
      LOADER_ZENOH_USER: viz
      LOADER_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_viz
    secrets: [zenoh_viz]
    healthcheck: {<<: *loader-health, test: ["CMD", "python", "-m", "runtime.health", "viz"]}

  foxglove_bridge:
    <<: *loader-service
    profiles: ["view"]
    command: ["python", "-m", "services.foxglove_bridge", "--config", "config/sim.toml"]
    environment:
      <<: *loader-env
      LOADER_ZENOH_USER: foxglove_bridge
      LOADER_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_foxglove_bridge
    secrets: [zenoh_foxglove_bridge]
    healthcheck: {<<: *loader-health, test: ["CMD", "python", "-m", "runtime.health", "foxglove_bridge"]}
    ports: ["127.0.0.1:8765:8765"]

  ros2_bridge:
    <<: *loader-service
    profiles: ["ros2"]
    command: ["python", "-m", "services.ros2_bridge", "--config", "config/sim.toml"]
    environment:
      <<: *loader-env
      LOADER_ZENOH_USER: ros2_bridge
      LOADER_ZENOH_PASSWORD_FILE: /run/secrets/zenoh_ros2_bridge
    secrets: [zenoh_ros2_bridge]
    healthcheck: {<<: *loader-health, test: ["CMD", "python", "-m", "runtime.health", "ros2_bridge"]}

# One password per service, written by config/router/make-secrets.sh (never committed).
secrets:
  zenoh_plant: {file: ./config/router/secrets/plant}
  zenoh_can_bridge: {file: ./config/router/secrets/can_bridge}
  zenoh_perception: {file: ./config/router/secrets/perception}
  zenoh_clustering: {file: ./config/router/secrets/clustering}
  zenoh_rendering: {file: ./config/router/secrets/rendering}
  zenoh_grasp: {file: ./config/router/secrets/grasp}
  zenoh_trajectory: {file: ./config/router/secrets/trajectory}
  zenoh_counting: {file: ./config/router/secrets/counting}
  zenoh_coordinator: {file: ./config/router/secrets/coordinator}
  zenoh_recorder: {file: ./config/router/secrets/recorder}
  zenoh_viz: {file: ./config/router/secrets/viz}
  zenoh_foxglove_bridge: {file: ./config/router/secrets/foxglove_bridge}
  zenoh_ros2_bridge: {file: ./config/router/secrets/ros2_bridge}

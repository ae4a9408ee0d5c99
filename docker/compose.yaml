# The simulated cell in containers (not built on the development machines: no Docker engine there).
#   docker compose -f docker/compose.yaml up
services:
  sim:
    build: {context: .., dockerfile: docker/Dockerfile}
    command: ros2 run nerfdyn_sim sim_node --ros-args -p rate_hz:=10.0
    network_mode: host
    ipc: host
    environment: [ROS_DOMAIN_ID=0, ROS_HOME=/data/ros_home]
    volumes: [../data:/data]
  record:
    build: {context: .., dockerfile: docker/Dockerfile}
    command: bash -c "sleep 3 && ros2 run nerfdyn_sim record --out /data/bags/rec_$$(date +%Y%m%d-%H%M%S)"
    network_mode: host
    ipc: host
    environment: [ROS_DOMAIN_ID=0, ROS_HOME=/data/ros_home]
    volumes: [../data:/data]
    depends_on: [sim]

# rosdep keys of this package's PyPI-only dependencies (MCAP recording; Ray, optional: the campaigns' --executor ray).
# Register once:
#   echo "yaml file://$PWD/rosdep/mppi_guidance_ros.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-mppi-guidance-ros.list
#   rosdep update
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
python3-mcap-ros2-support-pip:
  debian:
    pip:
      packages: [mcap-ros2-support]
  ubuntu:
    pip:
      packages: [mcap-ros2-support]
python3-ray-pip:
  debian:
    pip:
      packages: [ray]
  ubuntu:
    pip:
      packages: [ray]

# Parameters for flying a real vehicle: give this file after a node's own file, e.g.
#   ros2 run mppi_guidance_ros mppi_controller --ros-args \
#     --params-file $(ros2 pkg prefix mppi_guidance_ros)/share/mppi_guidance_ros/config/mppi_controller.yaml \
#     --params-file $(ros2 pkg prefix mppi_guidance_ros)/share/mppi_guidance_ros/config/vehicle.yaml
# (the later file wins). The nodes' own files are the simulation set: use_sim_time true, time from the
# simulator's /clock. A vehicle's autopilot stamps odometry with the wall clock and publishes no /clock:
# here every node runs on the wall clock, and the controller's mode auto is then real time.
/**:
  ros__parameters:
    use_sim_time: false

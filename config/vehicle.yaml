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
# The autopilot's odometry stamps are the wall clock's, not whole simulator steps: no snapping of observation times
# (the simulation set snaps them to the simulator's 0.01 s for a lockstep time base; jittered wall-clock stamps would
# fall on one step twice and be refused as not after the last one).
/**/ndo_estimator:
  ros__parameters:
    stamp_period: 0.0
# A vehicle turns by banking, through its roll loop. The controller's rollouts fly a model of that loop (set the three
# roll_* values to your vehicle's: ArduPilot's roll time constant, the roll-rate and bank limits of PX4 or ArduPilot;
# core/vehicle.py), its noise is correlated over the horizon and its plan smoothed (noise_correlation, savgol_window);
# a simulator used with this file flies the same vehicle. Over the 200 random missions on that vehicle this controller
# completes nearly all where the one without the model completes almost none (docs/RESULTS.md, "A vehicle with roll
# dynamics"). Every backend flies them (on the CUDA kernel: one thread per sample).
/**/mppi_controller:
  ros__parameters:
    roll_time_constant: 0.5     # [s]
    roll_rate_max_deg: 60.0     # [deg/s]
    roll_max_deg: 0.0           # [deg] (0: the bank limited by a_max alone)
    noise_correlation: 0.9      # smoothed sampling: each sample's noise correlated over about 10 steps
    savgol_window: 15           # the plan's Savitzky-Golay smoothing over 15 values (the last commands, then the plan)
/**/uav_simulator:
  ros__parameters:
    vehicle:
      roll_time_constant: 0.5
      roll_rate_max_deg: 60.0
      roll_max_deg: 0.0

# ndo_estimator: nonlinear disturbance observer of the wind (paper eq. 14).
# Use:  ros2 run mppi_guidance_ros ndo_estimator --ros-args --params-file config/ndo_estimator.yaml
# "/**/ndo_estimator" matches the node in any namespace (-r __ns:=/uav1); a plain "ndo_estimator:" key matches only "/ndo_estimator".
/**/ndo_estimator:
  ros__parameters:
    use_sim_time: true
    gain_x: 20.0                # [1/s] l_x: convergence rate of the east estimate
    gain_y: 20.0                # [1/s] l_y
    airspeed: 10.0              # [m/s] V
    stamp_period: 0.01          # [s] snap observation times to multiples of the simulator's sim_dt (0: off)
    map_frame: map
    diagnostics_period: 1.0     # [s]
    max_stamp_jump: 10.0        # [s] reject odometry stamped this far ahead (of the last one or the clock)

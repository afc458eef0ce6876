# uav_simulator: truth simulator of the planar UAV (paper eqs. 1-3). Units SI, map = ENU.
# Use:  ros2 run mppi_guidance_ros uav_simulator --ros-args --params-file config/uav_simulator.yaml
# Doubles must be written with a decimal point (10.0, not 10): ROS parameters are typed.
# "/**/uav_simulator" matches the node in any namespace (-r __ns:=/uav1); a plain "uav_simulator:" key matches only "/uav_simulator".
/**/uav_simulator:
  ros__parameters:
    use_sim_time: true          # the simulator owns time and publishes /clock
    airspeed: 10.0              # [m/s] V
    sim_dt: 0.01                # [s] simulation step (read-only)
    a_max: 30.0                 # [m/s^2] commands are saturated at this lateral acceleration
    vehicle:                    # roll dynamics between the command and the acceleration flown; 0: off (the paper's)
      roll_time_constant: 0.0   # [s] roll loop time constant (typical fixed wing: 0.5)
      roll_rate_max_deg: 0.0    # [deg/s] roll-rate limit (typical: 60)
      roll_max_deg: 0.0         # [deg] bank-angle limit, a = g tan(roll) (typical: 45)
    initial:                    # read-only: applied at start
      x: 0.0                    # [m] east
      y: 0.0                    # [m] north
      yaw: 0.0                  # [rad] heading, CCW from east
    wind:
      model: none               # none | constant | sinusoid | gust
      x: 0.0                    # [m/s] constant: east component
      y: 0.0                    # [m/s] constant: north component
      mean: [0.0, 0.0]          # [m/s] sinusoid/gust mean [east, north]
      amplitude: [0.0, 0.0]     # [m/s] sinusoid amplitude
      frequency: [0.0, 0.0]     # [Hz] sinusoid frequency
      phase: [0.0, 0.0]         # [rad] sinusoid phase
      intensity: 1.0            # [m/s] gust std per axis
      f_min: 0.02               # [Hz] gust band
      f_max: 2.0                # [Hz]
      components: 16            # gust sinusoids per axis
      seed: 0                   # gust seed
    mode: lockstep              # lockstep | realtime (read-only)
    real_time_factor: 1.0       # realtime: sim seconds per wall second
    command_timeout: 1.0        # [s] lockstep: wall wait for a step's command; realtime: staleness (sim time)
    command_hold_time: 0.5      # [s] a stale command is reused this long, then zero is held
    publish_clock: true         # publish /clock (read-only); realtime without it: stamps from the node clock
    stop_on_complete: true      # stop when guidance/complete is true
    duration: 0.0               # [s] stop at this sim time (0: no limit)
    start_subscribers: 0        # wait for this many odom subscribers before the first state (read-only)
    start_timeout: 10.0         # [s, wall] realtime: then start anyway (warned); lockstep keeps waiting (read-only)
    command_max_age: 0.5        # [s, stamps] realtime: a command answering an older pose is stale
    realtime_start: auto        # realtime: auto | first_command (owning /clock: the clock waits at 0 for the first
                                #   command, no unguided start) | at_once (fly from the start); read-only
    command_timing: arrival     # realtime: arrival (a command acts from when it arrives, as on a vehicle) | tick
    map_frame: map
    base_frame: base_link
    diagnostics_period: 1.0     # [s]

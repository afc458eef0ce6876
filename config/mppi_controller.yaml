# mppi_controller: MPPI guidance (paper Algorithm 1) at the paper's sizes (K = 4096, N = 100 at 0.01 s) flying the
# shipped controller, cost.type robust (core/settings.py ROBUST_COST / ROBUST_MPPI; the same preset as `cost: robust`
# in a scenario or a campaign): the stage terms (path distance, 0.5 x target distance, |course - nearest leg's angle|,
# the progress shortfall along the path, the completion hold), the minimax cost-to-go (weight 3), lambda 1, R 1e-4,
# the saturated samples and prefixes, the re-warm and the plan margin, on the wind estimate. Its MPPI and cost values
# below are the node's defaults; a cost.* weight given overrides that term of the preset (RESULTS.md, "Wind envelope").
# The paper's case study 4.1 instead: cost.type pursuit, lambda 1000, control_weight 0.01; 4.2/4.3: cost.type complex.
# These sizes hold 100 Hz on a CUDA GPU (fused kernel); on two CPU cores (JIT backend, numba) they do not, and the node
# says so at start (real_time_note: use the fast preset or deadline_policy adapt there; docs/PERFORMANCE.md).
# Use:  ros2 run mppi_guidance_ros mppi_controller --ros-args --params-file config/mppi_controller.yaml
# The "fast" preset of the demo is samples 1024, horizon 20, control_dt 0.05 and lambda x 0.2.
# "/**/mppi_controller" matches the node in any namespace (-r __ns:=/uav1); a plain "mppi_controller:" key matches only "/mppi_controller".
/**/mppi_controller:
  ros__parameters:
    use_sim_time: true
    samples: 4096               # K (read-only)
    horizon: 100                # N (read-only)
    control_dt: 0.01            # [s] control period and rollout step
    lambda: 1.0                 # temperature (1 for the robust and complex costs; 1000 for pursuit)
    noise_sigma: 10.0           # [m/s^2] std of the sampled lateral acceleration
    nu: 1000.0                  # exploration variance
    control_weight: 0.0001      # R [1/(m/s^2)^2] (the robust and complex costs; the paper uses 0.01 with eq. 12 at lambda 1000)
    a_max: 30.0                 # [m/s^2]
    iterations: 1               # MPPI updates per control step
    warmup_iterations: 10       # MPPI updates at the first step (cold start)
    saturated_samples: true     # samples 0 and 1 = constant full-left / full-right turn (strong wind: RESULTS.md)
    saturated_prefixes: 3       # 6 more: full left / right for the first 25, 50, 75 steps, then the plan
    rewarm_wind: 0.5            # [m/s] warm up again (warmup_iterations) when the wind estimate moves this far
    plan_margin: 0.2            # the plan may reach 20 % past a_max (samples and commands are clipped to a_max)
    roll_time_constant: 0.0     # [s] the rollouts' roll model (core/vehicle.py): set these three to the vehicle's roll
    roll_rate_max_deg: 0.0      # [deg/s]   loop (config/vehicle.yaml does); 0: the paper's vehicle
    roll_max_deg: 0.0           # [deg]
    noise_correlation: 0.0      # smoothed sampling: each sample's noise an autoregression over the horizon (0: white)
    savgol_window: 0            # the plan smoothed by a Savitzky-Golay filter of this many values (odd; 0: off;
    savgol_order: 2             #   config/vehicle.yaml smooths: docs/RESULTS.md)
    cost:
      type: robust              # robust (the shipped preset; the weights below are its terms) | weights | pursuit (eq. 12) | complex (eq. 13)
      gain: 2.0                 # pursuit gain k in the pursuit-effort term
      terminal_weight: 0.0
      completion: hold          # after a rollout completes the task: stop (paper) | hold (its last cost repeats) | preset (robust: hold)
      path_distance: 1.0        # robust and weights
      target_distance: 0.5
      heading_error: 1.0
      heading_reference: track  # path | los | course (against the target's leg) | track (against the nearest leg)
      heading_form: abs         # abs | squared
      pursuit_effort: 0.0
      control_effort: 0.0
      command_rate: 0.0         # [1/(m/s^2)^2] (a_t - a_(t-1))^2 per rollout step
      progress: 1.0             # shortfall of the along-track (or towards-target) ground speed
      progress_reference: path  # path | target
      corridor: 0.0             # [1/m^2] w max(0, d - corridor_width)^2 (see docs/RESULTS.md "Wind envelope")
      corridor_width: 1.0       # [m]
      cost_to_go: 3.0           # robust / weights: w N max(peak path distance, J(x_N)), J the minimax cost-to-go of
                                #   the path in the wind estimate (a worker process computes its grid; 0: off)
      cost_to_go_cell: 0.5      # [m] its grid cell in x and y
      cost_to_go_heading_cell: 15.0   # [deg] its grid cell in heading
      cost_to_go_distance_weight: 0.015  # metres of value per metre flown to the end
      cost_to_go_wind_tolerance: 0.5     # [m/s] recompute the grid when the wind estimate moves this far
      cost_to_go_max_cells: 1000000      # a larger path's grid is not computed (WARN, flying without the term)
      cost_to_go_margin: 6.0             # [m] the grid extends this far beyond the path's bounding box
      cost_to_go_max_time: 120.0         # [s] of flight: the value iteration's limit
      cost_to_go_reach: 100.0            # [m] a grid covers this much of the path ahead of the target (at most)
      cost_to_go_settle: 0.25            # [s] request a grid once the wind estimate has held this long
      cost_to_go_stall_window: 3.0       # [s] stalled: the target advanced less than stall_rate x this over this long
      cost_to_go_stall_rate: 0.3         # [m/s] (0: never stalled)
      cost_to_go_stall_hold: 5.0         # [s] a stall suspends the term this long
      cost_to_go_stall_policy: 2.0       # [s] stalled (target < 0.3 m/s over 3 s): the grid's own policy flies this long
      cost_to_go_peak_substeps: 4        # the peak path distance of a step: the largest at this many points along it
      keep_out:
        penalty: 10000.0        # cost per step inside a zone; zones: [x, y, r, ...] (none by default)
    airspeed: 10.0              # [m/s] V in the rollouts
    look_ahead: 5.0             # [m] R_la in the rollouts
    use_wind_estimate: true     # subscribe wind/estimate (read-only); the robust cost's course term needs it
    max_wind: 0.0               # [m/s] reject faster estimates (0: the airspeed)
    device: auto                # auto | cpu | cuda (read-only)
    backend: auto               # auto (kernel on CUDA; jit on the CPU when numba imports, else array) | array | kernel | jit (read-only)
    seed: 0                     # (read-only)
    publish_candidates: false   # ~/candidate_trajectories when subscribed
    candidates_count: 32
    on_complete: loiter         # after guidance/complete: loiter (circle the last waypoint) | zero | stop
    loiter_radius: 20.0         # [m] loiter circle around the last waypoint
    loiter_direction: ccw       # ccw (left turns) | cw
    publish_setpoints: false    # also cmd/yaw_rate (a/V), cmd/bank_angle (atan(a/g)), cmd/roll_setpoint
    map_frame: map
    base_frame: base_link
    diagnostics_period: 1.0     # [s]
    odom_timeout: 0.5           # [s, node clock] no odometry this long: command zero, diagnostics ERROR
    max_stamp_jump: 10.0        # [s] reject inputs stamped this far ahead (of the last one or the clock)
    wind_timeout: 0.2           # [s, stamps] poses this long without wind/estimate: stop waiting, use the fallback
    wind_hold_time: 1.0         # [s, stamps] fallback: the last estimate while younger than this, then no wind
    mode: auto                  # auto | lockstep | realtime (read-only); auto: realtime unless use_sim_time, and
                                #   realtime as soon as the odometry is seen not to wait for the commands
    deadline_policy: none       # none | adapt (realtime: shrink iterations, then K, to meet control_dt)
    min_samples: 512            # adapt: the fewest active samples
    warmup_max_time: 0.1        # [s] realtime: bound of a cold start's warm-up (with warmup_iterations)
    stall:                      # along-path progress watchdog on /diagnostics (reports only)
      min_rate: 0.5             # [m/s] virtual-target progress below this is a stall (0: off)
      warn_after: 3.0           # [s] WARN after this long stalled
      error_after: 10.0         # [s] ERROR after this long stalled (>= warn_after)
    latency_compensation: true  # realtime: solve from the pose predicted forward by the recent median latency
    max_command_age: 0.5        # [s, node clock] realtime: ERROR when the newest command answers an older pose

name: missions_base
description: Not in the paper - the base of the random-mission campaign (config/campaigns/missions.yaml, which draws the path, start and wind of every flight) - the shipped MPPI (cost robust, the mppi_controller node's settings) against NPFG, L1 and pursuit, NDO on.
duration: 180.0         # [s] upper bound; a mission flies at most 2.5 x its ideal time + 20 s, and ends when complete
sim_dt: 0.01            # [s]
airspeed: 10.0          # [m/s] V
look_ahead: 5.0         # [m] R_la
a_max: 30.0             # [m/s^2]
pursuit: {gain: 2.0}
ndo: {gain_x: 20.0, gain_y: 20.0}
presets:
  paper: {}             # config/mppi_controller.yaml's sizes (K 4096, N 100 at 0.01 s)
  fast: {samples: 1024, horizon: 20, control_dt: 0.05, lambda_scale: 0.2}   # the demo's fast preset
waypoints: [[0.0, 0.0], [40.0, 0.0], [40.0, 30.0]]   # replaced by every mission's path
initial_state: {x: 0.0, y: -8.0, heading_deg: 90.0}
score: {cost: wind_track}   # the wind-robust stage costs summed over sim steps (as trapezoid_strong_wind)
mppi:                   # config/mppi_controller.yaml: K, N, control_dt, noise; cost robust adds the rest of its
  samples: 4096         # settings (core/settings.py ROBUST_MPPI: lambda 1, R 1e-4, warm-up 10, saturated samples
  horizon: 100          # and prefixes 3, rewarm_wind 0.5, plan_margin 0.2) and its terms (ROBUST_COST: cost-to-go 3)
  control_dt: 0.01
  noise_sigma: 10.0
  nu: 1000.0
  cost: {cost: robust}
wind: {model: none}     # replaced by every mission's wind
npfg: {period: 1.5, damping: 0.7}
runs:
  - {name: mppi_shipped, controller: mppi, wind_estimate: ndo}
  - {name: npfg, controller: npfg, wind_estimate: ndo}
  - {name: l1, controller: l1, wind_estimate: ndo}
  - {name: pursuit, controller: pursuit}
  # the shipped MPPI for a vehicle with roll dynamics (config/campaigns/missions_vehicle.yaml, config/vehicle.yaml): its
  # rollouts fly the realistic vehicle's roll loop (0.5 s, 60 deg/s), its noise is correlated over the horizon (0.9) and
  # its plan smoothed (Savitzky-Golay over 15 values)
  - {name: mppi_vehicle, controller: mppi, wind_estimate: ndo,
     mppi: {roll_time_constant: 0.5, roll_rate_max_deg: 60.0, noise_correlation: 0.9, savgol_window: 15}}
  # the same smoothing on the paper's vehicle (config/campaigns/missions_smooth.yaml)
  - {name: mppi_smooth, controller: mppi, wind_estimate: ndo, mppi: {noise_correlation: 0.8, savgol_window: 9}}
  # variants of the shipped MPPI compared on the same missions (config/campaigns/missions_variants.yaml): the
  # cost-to-go's distance weight 0.04 and 0.02 (shipped 0.015), and a lighter smoothing
  - {name: mppi_distance_weight_004, controller: mppi, wind_estimate: ndo,
     mppi: {cost: {cost: robust, cost_to_go: {weight: 3.0, distance_weight: 0.04}}}}
  - {name: mppi_distance_weight_002, controller: mppi, wind_estimate: ndo,
     mppi: {cost: {cost: robust, cost_to_go: {weight: 3.0, distance_weight: 0.02}}}}
  - {name: mppi_smooth_06, controller: mppi, wind_estimate: ndo, mppi: {noise_correlation: 0.6, savgol_window: 9}}
  # the cost-to-go's weight 1, 2 and 2.5 (shipped 3; config/campaigns/missions_cost_to_go_weight.yaml)
  - {name: mppi_cost_to_go_1, controller: mppi, wind_estimate: ndo, mppi: {cost: {cost: robust, cost_to_go: {weight: 1.0}}}}
  - {name: mppi_cost_to_go_2, controller: mppi, wind_estimate: ndo, mppi: {cost: {cost: robust, cost_to_go: {weight: 2.0}}}}
  - {name: mppi_cost_to_go_25, controller: mppi, wind_estimate: ndo,
     mppi: {cost: {cost: robust, cost_to_go: {weight: 2.5}}}}
  # the grids handed out 0.3 s after their request in lockstep (shipped 1 s; a node uses a grid when its worker has it)
  - {name: mppi_grid_delay_03, controller: mppi, wind_estimate: ndo,
     mppi: {cost: {cost: robust, cost_to_go: {weight: 3.0, delay: 0.3}}}}

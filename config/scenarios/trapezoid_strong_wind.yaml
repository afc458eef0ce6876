name: trapezoid_strong_wind
description: Not in the paper (the wind envelope study, docs/RESULTS.md) - the trapezoid in a steady 9 m/s wind from the south (0.9 V, across the first and last legs), NDO on - the shipped MPPI (robust) against NPFG, L1, pursuit, MPPI with the stage costs alone (wind_track) and MPPI with the paper's eq. 13 cost.
duration: 60.0          # [s] upper bound; a run ends when the task is complete
sim_dt: 0.01            # [s]
airspeed: 10.0          # [m/s] V
look_ahead: 5.0         # [m] R_la
a_max: 30.0             # [m/s^2]
pursuit: {gain: 2.0}
ndo: {gain_x: 20.0, gain_y: 20.0}
presets:
  paper: {}             # this scenario is not the paper's: "paper" flies the settings below
  fast: {samples: 1024, horizon: 20, control_dt: 0.05}   # the same settings (already fast)
waypoints: [[0.0, 0.0], [20.0, 0.0], [30.0, 20.0], [0.0, 20.0]]
initial_state: {x: 0.0, y: 0.0, heading_deg: 0.0}
score: {cost: wind_track}   # the wind-robust stage costs summed over sim steps (eq. 13 would penalise the crab angle)
mppi:
  samples: 1024
  horizon: 20
  control_dt: 0.05
  lambda: 0.2           # the wind envelope's value (fast preset: 1 x 0.2); lambda 1 at N = 20 stalls here
  noise_sigma: 10.0
  nu: 1000.0
  warmup_iterations: 10
  control_weight: 0.0001
  saturated_samples: true   # samples 0, 1 = constant full-left / full-right turn (docs/RESULTS.md, "Wind envelope")
  cost: {cost: wind_track}  # path distance + 0.5 target distance + |course - nearest leg's angle| + 2 x progress shortfall to the target
wind: {model: constant, x: 0.0, y: 9.0}   # [m/s] blowing north
npfg: {period: 1.5, damping: 0.7}
runs:
  # the shipped controller (core/settings.py ROBUST_COST, ROBUST_MPPI): the stage terms with the progress along the path
  # (weight 1), the minimax cost-to-go 3 N max(the rollout's peak path distance, J(its last state)), the saturated
  # prefixes, the re-warm and the plan margin, beneath the settings above (lambda 0.2: fast)
  - {name: mppi_robust, controller: mppi, wind_estimate: ndo, mppi: {cost: {cost: robust}}}
  - {name: mppi_wind_track, controller: mppi, wind_estimate: ndo}
  - {name: npfg, controller: npfg, wind_estimate: ndo}
  - {name: l1, controller: l1, wind_estimate: ndo}
  - {name: pursuit, controller: pursuit}
  - {name: mppi_paper_cost, controller: mppi, wind_estimate: ndo, mppi: {saturated_samples: false, cost: {cost: complex}}}

# The shipped controller (`cost: robust`: the cost-to-go grid per flight, the re-warm, the plan's margin, the
# saturated samples and prefixes) against NPFG, L1 and pursuit on the trapezoid in steady winds of up to 0.9 V
# from any direction, every flight with the NDO's estimate; every controller on the batched engines.
name: shipped_strong_wind_mc
description: the shipped MPPI against NPFG, L1 and pursuit on the trapezoid in steady winds of 0-9 m/s (0-0.9 V) from any direction
scenario: trapezoid_strong_wind
preset: paper
runs: [mppi_robust, npfg, l1, pursuit]
baseline: npfg
flights: 1000
master_seed: 11
duration: 30.0
vary:
  wind: {model: constant, speed: [0.0, 9.0], direction_deg: [0.0, 360.0]}
  initial_state: {x: [-2.0, 2.0], y: [-2.0, 2.0], heading_deg: [-30.0, 30.0]}

# Random missions: variants of the shipped MPPI on the missions of config/campaigns/missions.yaml against NPFG:
# the cost-to-go distance weight 0.04 and 0.02 (shipped: 0.015), correlation 0.6 with a 9-value filter and the lockstep grids
# handed out 0.3 s after their request (shipped: 1 s) (docs/RESULTS.md).
#   python benchmarks/missions.py --campaign missions_variants --flights 1000 --device cuda --preset paper --out DIR
name: missions_variants
description: Random missions - variants of the shipped MPPI (cost-to-go distance weight, smoothing) vs NPFG
scenario: ../scenarios/missions_base.yaml
preset: fast
runs: [mppi_shipped, mppi_distance_weight_004, mppi_distance_weight_002, mppi_smooth_06, mppi_grid_delay_03, npfg]
baseline: npfg
flights: 200
master_seed: 0
paths:
  random:
    families: [lap, orbit, survey, out_and_back, polyline]
    path_length: [40.0, 300.0]
    leg_length: [5.0, 200.0]
    turn_deg: [0.0, 170.0]
    start_offset: [3.0, 15.0]
    heading_offset_deg: [20.0, 180.0]
    wind_ratio: [0.0, 0.9]
    models: [constant, sinusoid, gust]
    time_factor: 2.5
    time_margin: 20.0
detectors: {excursion_limit: 10.0, stall_rate: 0.3, stall_window: 3.0}

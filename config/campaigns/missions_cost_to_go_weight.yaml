# Random missions: the shipped MPPI with the cost-to-go's weight 1, 2 and 2.5 (shipped: 3) on the missions of
# config/campaigns/missions.yaml against NPFG (docs/RESULTS.md, "Random missions"; each flight's noise seed is its
# mission's, so the rows equal those of the shipped campaign's runs).
#   python benchmarks/missions.py --campaign missions_cost_to_go_weight --flights 200 --jobs 2 --gallery 0 --out DIR
name: missions_cost_to_go_weight
description: Random missions - the shipped MPPI with the cost-to-go's weight 1, 2 and 2.5 (shipped 3) vs NPFG
scenario: ../scenarios/missions_base.yaml
preset: fast
runs: [mppi_cost_to_go_1, mppi_cost_to_go_2, mppi_cost_to_go_25, npfg]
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

# Random missions, the paper's vehicle: the missions of config/campaigns/missions.yaml, the shipped MPPI as it is and
# with its noise correlated over the horizon and its plan smoothed (mppi_smooth: config/vehicle.yaml's smoothing
# without its roll model), against NPFG.
#   python benchmarks/missions.py --campaign missions_smooth --jobs 2 --out docs/results/missions_smooth
name: missions_smooth
description: Random missions, the paper's vehicle - the shipped MPPI with and without the smoothing vs NPFG
scenario: ../scenarios/missions_base.yaml
preset: fast
runs: [mppi_shipped, mppi_smooth, npfg]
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

# Random missions: the shipped MPPI (config/scenarios/missions_base.yaml: cost robust, the mppi_controller node's
# settings at the fast preset's sizes) against NPFG, L1 and pursuit, each mission its own path, start and wind:
# closed laps (3-8 sides), orbits, lawnmower and zigzag surveys, out-and-back, random polylines (turns 0-170 deg);
# legs 5-200 m, paths 40-300 m; the start 3-15 m off the first leg, 20-180 deg off its heading; a constant,
# sinusoidal or gusty wind of up to 0.9 x the airspeed from any direction. The missions fly batched (a path per
# flight; on a GPU the cost-to-go grids too); on the CPU the shipped MPPI's flights fly alone on the jit, in
# --jobs N processes. benchmarks/missions.py flies this file and reports on it.
#   mppi_guidance_campaign --campaign-file missions --jobs 2 --output results/missions
#   mppi_guidance_campaign --campaign-file missions --flights 20 --flight 17 --output replay_17
name: missions
description: Random missions (laps, orbits, surveys, out-and-back, polylines; wind up to 0.9 V) - the shipped MPPI vs NPFG, L1, pursuit
scenario: ../scenarios/missions_base.yaml
preset: fast
runs: [mppi_shipped, npfg, l1, pursuit]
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

# Random missions on a vehicle with roll dynamics (core/vehicle.py `realistic`: roll time constant 0.5 s, roll rate
# <= 60 deg/s): the missions of config/campaigns/missions.yaml (the same paths, starts and winds), the shipped MPPI
# as it is and with the vehicle's roll model in its rollouts, correlated noise and its plan smoothed (mppi_vehicle:
# config/vehicle.yaml's controller), against NPFG, L1 and pursuit.
#   python benchmarks/missions.py --campaign missions_vehicle --jobs 2 --out docs/results/missions_vehicle
name: missions_vehicle
description: Random missions on the realistic vehicle (roll lag 0.5 s, 60 deg/s) - the shipped MPPI with and without the vehicle's roll model and smoothing vs NPFG, L1, pursuit
scenario: ../scenarios/missions_base.yaml
preset: fast
runs: [mppi_shipped, mppi_vehicle, npfg, l1, pursuit]
vehicle: realistic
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

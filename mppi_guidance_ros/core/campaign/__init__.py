"""Monte-Carlo campaigns: thousands of closed-loop flights advanced together (ROS-free).

* :mod:`.spec`: campaign files (base scenario, what varies, M, master seed), every flight
  reproducible alone from ``(master_seed, index)``;
* :mod:`.engine`: the batched closed loop (simulator, virtual target, NDO on arrays of M;
  the CPU batched MPPI solver);
* :mod:`.baselines`: the guidance laws of the batched closed loop (pursuit, L1, NPFG) on arrays of flights;
* :mod:`.batched_cuda`: the CUDA solver, M x K samples in one fused launch;
* :mod:`.perflight`: the per-flight engine (every flight alone by the scenario runner, in a process
  pool: every controller and MPPI setting);
* :mod:`.missions`: random missions (a path, start and wind per variation);
* :mod:`.detectors`: failure detectors over a flight's trajectory (extra turns, stalls, turn-arounds,
  time over ideal, excursions over a limit), in every engine's rows;
* :mod:`.replay`: one flight again alone, and its scenario file;
* :mod:`.planner`: planning, shards, batches, the engine of each run, row labels;
* :mod:`.report`: CSV/JSON, merging shards, statistics (win rates with confidence intervals,
  cost ratios, percentiles, sweeps).
"""

from .engine import BatchedNDO, BatchedWind, CpuBatchedMPPI, fly_batch
from .report import aggregate, merge_parts, read_csv, write_csv
from .planner import parse_shard, plan, run_campaign
from .spec import (CampaignSpec, campaign_from_scenario, draw_variation, flight_case, load_campaign,
                   parse_campaign)

__all__ = ["BatchedNDO", "BatchedWind", "CpuBatchedMPPI", "fly_batch", "aggregate", "merge_parts", "read_csv",
           "write_csv", "parse_shard", "plan", "run_campaign", "CampaignSpec", "campaign_from_scenario",
           "draw_variation", "flight_case", "load_campaign", "parse_campaign"]

#!/usr/bin/env bash
# One device call: the GPU test files, then the GPU speed of this tree against an earlier one.
# Prepare here (the folders are git-ignored; name them in the device tool's carry):
#   .whl/      the cp312 ROS wheels plus hypothesis, sortedcontainers, lark-parser and an empy wheel
#              (../shared/ENVIRONMENT.md says how);
#   out/head/  git archive HEAD | tar -x -C out/head   (the committed tree: edits in progress stay home);
#   out/old/   git archive <earlier commit> mppi_guidance_ros benchmarks config | tar -x -C out/old.
# Then run `bash benchmarks/device_check.sh` on the device with carry [".whl", "out/old", "out/head"].
# Writes $OUT/tests.txt, $OUT/bench.txt (nvidia-smi, bench_gpu closed loop of both trees, the array path's paper
# preset left out), $OUT/variants.txt and .json (bench_mppi's flyable-command variants on the kernel; sg9_host / sg9:
# the plan's filter on the host / on the device) and, with KV=1,
# $OUT/kv.txt (bench_kernel_variants with the earlier kernel sources, where their struct Prm is this host's).
# TEST_S bounds the tests [s]; TESTS replaces the test files; BENCH_ROUNDS=0 leaves the closed-loop comparison out;
# VARIANTS=0 leaves the variants out; HOST=1 adds $OUT/host/host_overhead.{md,json} (benchmarks/host_overhead.py).
set -u
cd "$(dirname "$(readlink -f "$0")")/.."
python3 -m pip install -q --no-index --no-deps --no-compile .whl/*.whl > /tmp/pip.txt 2>&1 || tail -3 /tmp/pip.txt
B=$OUT/bench.txt
nvidia-smi --query-gpu=name,driver_version,clocks.sm,clocks.max.sm --format=csv > $B 2>&1
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=$((RANDOM%102)) PYTHONUNBUFFERED=1
T0=$(date +%s)
cd out/head   # the committed tree (HEAD), not the working tree's edits in progress
export PYTHONPATH=$PWD
TESTS=${TESTS:-"test/test_cost_terms.py test/test_gpu_backend.py test/test_kernel_package.py test/test_wind_gpu.py \
  test/test_reliability_gpu.py test/test_settings_table.py test/test_fleet.py test/test_campaign.py test/test_cost_to_go.py \
  test/test_plan_margin.py test/test_peak_substeps.py test/test_rollout_vehicle.py test/test_jit_backend.py \
  test/test_gpu_flyable.py test/test_smoothing.py test/test_lifecycle.py test/test_batched_settings.py \
  test/test_kernel_smoothing.py"}
timeout ${TEST_S:-200} python3 -m pytest -q -p no:cacheprovider $TESTS \
  > $OUT/tests.txt 2>&1
echo "tests rc=$? $(( $(date +%s) - T0 )) s" >> $OUT/tests.txt
tail -5 $OUT/tests.txt
cd ../..
for round in $(seq 1 ${BENCH_ROUNDS:-1}); do
  for tree in new old; do
    P=out/head; [ $tree = old ] && P=out/old
    echo "=== $tree round $round" >> $B
    (cd $P && PYTHONPATH=. timeout 60 python3 benchmarks/bench_gpu.py --sections info,closed_loop --skip-slow --out /tmp/b_${tree}_$round >> $B 2>&1; echo "rc=$?" >> $B)
  done
done
cd out/head
if [ "${HOST:-0}" = 1 ]; then
  PYTHONPATH=. timeout 150 python3 benchmarks/host_overhead.py --backends kernel --steps 500 --out $OUT/host > $OUT/host.txt 2>&1
  tail -n 8 $OUT/host.txt
fi
[ "${VARIANTS:-1}" = 0 ] && exit 0
PYTHONPATH=. timeout 150 python3 benchmarks/bench_mppi.py --device cuda --backends kernel --samples 1024,4096 \
  --horizons 20,100 --variants plain,roll,corr,sg9_host,sg9,rate,vehicle --json $OUT/variants.json > $OUT/variants.txt 2>&1
MPPI_CUDA_GROUP=1 PYTHONPATH=. timeout 60 python3 benchmarks/bench_mppi.py --device cuda --backends kernel \
  --samples 1024,4096 --horizons 20,100 --variants plain,sg9_host,sg9 --json $OUT/variants_g1.json > $OUT/variants_g1.txt 2>&1
tail -n 30 $OUT/variants.txt $OUT/variants_g1.txt
if [ "${KV:-0}" = 1 ]; then
  PYTHONPATH=. timeout 60 python3 benchmarks/bench_kernel_variants.py --out /tmp/kv --old ../old/mppi_guidance_ros/core/kernels --quick > $OUT/kv.txt 2>&1
  tail -n 30 $OUT/kv.txt
fi

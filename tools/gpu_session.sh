#!/usr/bin/env bash
# One GPU-machine session: install wpcanode over the unpacked gpu-pack site (PYTHONPATH=/tmp/site),
# then run the named steps, writing everything under $OUT. Usage: tools/gpu_session.sh STEP...
#   bench-sim   wpcanode bench sim on cuda (JSON + log)
#   tests       the test suite, which adds the cuda device to the device-parametrised tests
set -uo pipefail
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
python3 -m pip install -q --no-deps --no-build-isolation --no-index --target /tmp/wpc . >/dev/null 2>&1 || python3 -m pip install -q --no-deps --no-build-isolation --no-index -e . || exit 1
export PYTHONPATH=/tmp/wpc:/tmp/site
nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.sm --format=csv | tee "$OUT/gpu.txt"
for step in "$@"; do
  case $step in
    bench-sim) python3 -m wpcanode.cli bench sim --device cuda:0 --json "$OUT/bench_sim_gpu.json" 2>&1 | tee "$OUT/bench_sim_gpu.log" ;;
    tests) (cd tests && python3 -m pytest -x -q -p no:cacheprovider --rootdir=. . 2>&1 | tee "$OUT/tests_gpu.log") ;;
    *) echo "unknown step $step" ;;
  esac
done

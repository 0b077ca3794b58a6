#!/usr/bin/env bash
# Runs the fuzz targets one after another, each for SECONDS (default 600), on one core at the
# lowest priority, starting from the committed seeds; prints each one's executions and outcome.
#   CC=clang CXX=clang++ cmake -S . -B build-fuzz -G Ninja -DVIGT_FUZZ=ON -DCMAKE_BUILD_TYPE=RelWithDebInfo
#   cmake --build build-fuzz --target fuzz_safetensors fuzz_lidar fuzz_calib fuzz_image fuzz_occ3d fuzz_config
#   bash tests/fuzz/run_fuzzers.sh [SECONDS] [READER...]
# New inputs go to build-fuzz/fuzz-runs/<reader>/corpus (not committed), crashes to .../artifacts;
# a crashing input, once the reader is fixed, belongs in tests/fuzz/corpus/<reader>/.
set -uo pipefail
cd "$(dirname "$0")/../.."
secs=${1:-600}
shift || true
readers=("$@")
[ ${#readers[@]} -eq 0 ] && readers=(safetensors lidar calib image occ3d config)
build=${BUILD:-build-fuzz}
out=${OUT:-$build/fuzz-runs}
for r in "${readers[@]}"; do
  mkdir -p "$out/$r/corpus" "$out/$r/artifacts"
  # -timeout: an input taking 60 s is a hang (the 2-core dev machine is often loaded 8x, and ASan makes libstb's realloc-heavy inflate slow); -rss_limit_mb: one taking 2 GiB is a memory bug.
  nice -n 19 "$build/tests/fuzz/fuzz_$r" -max_total_time="$secs" -timeout=60 -rss_limit_mb=2048 -print_final_stats=1 \
    -artifact_prefix="$out/$r/artifacts/" "$out/$r/corpus" "tests/fuzz/corpus/$r" > "$out/$r/log.txt" 2>&1
  code=$?
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$out/$r/log.txt" | grep -o '[0-9]*$')
  echo "fuzz_$r: exit $code, ${execs:-?} executions in ${secs} s, $(ls "$out/$r/artifacts" | wc -l) artifacts"
done

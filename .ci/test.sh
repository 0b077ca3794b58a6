#!/usr/bin/env bash
# The README's test command: install what is needed, build, run every test.
#   bash .ci/test.sh            (Release build in build/)
#   VIGT_SANITIZE=ON bash .ci/test.sh   (AddressSanitizer + UBSan build in build-sanitize/)
set -euo pipefail
cd "$(dirname "$0")/.."
bash .ci/install-deps.sh
jobs=$(nproc)
if [ "${VIGT_SANITIZE:-OFF}" = "ON" ]; then
  dir=build-sanitize
  # No CUDA here: CI has no GPU to run the device kernels, the Release pass already compiles them,
  # and leaving them out keeps the two passes inside CI's 30 minutes on 2 cores.
  # -O1 -g1 (line tables): the usual sanitizer setting, enough for symbolized reports; the whole
  # build took 1862 job-seconds against 2640 at -O2 -g (both measured on the loaded dev box).
  # The integration tests that launch whole programs over and over (crash/: ~20 kills and resumes,
  # distributed/: mpirun, the Chromium screenshot, the examples) run in the Release pass only.
  cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g1 -DNDEBUG" \
    -DVIGT_SANITIZE=ON -DVIGT_BUILD_BENCH=OFF -DVIGT_BUILD_EXAMPLES=OFF -DVIGT_CUDA=OFF
  skip_tests="^(crash/|distributed/|report/headless Chromium)"
  export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1
  export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
else
  dir=build
  skip_tests=""
  cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=Release
fi
start=$SECONDS
cmake --build "$dir" -j"$jobs"
echo "== $dir: built in $((SECONDS - start)) s"
start=$SECONDS
ctest --test-dir "$dir" -j"$jobs" --output-on-failure --timeout 900 ${skip_tests:+-E "$skip_tests"}
echo "== $dir: tests ran in $((SECONDS - start)) s"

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
  # -O1 -g1 (line tables): the usual sanitizer setting; enough for symbolized reports, and a third
  # less compile and link time than -O2 -g on the 2-core CI machine.
  cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g1 -DNDEBUG" \
    -DVIGT_SANITIZE=ON -DVIGT_BUILD_BENCH=OFF -DVIGT_CUDA=OFF
  export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1
  export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
else
  dir=build
  cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=Release
fi
start=$SECONDS
cmake --build "$dir" -j"$jobs"
echo "== $dir: built in $((SECONDS - start)) s"
start=$SECONDS
ctest --test-dir "$dir" -j"$jobs" --output-on-failure --timeout 900
echo "== $dir: tests ran in $((SECONDS - start)) s"

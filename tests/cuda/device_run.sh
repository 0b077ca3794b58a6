#!/bin/bash
# Runs the CUDA test binaries on a GPU machine that cannot build this project (the lent device
# machine has nvcc but not doctest/Eigen/nlohmann-json), logging under $OUT (default: ./cuda-logs).
# Here, after `ninja -C build-cuda-ops test_ops test_cuda test_cuda_ops`:
#   mkdir -p .devbin-ops && cp build-cuda-ops/tests/ops/test_ops build-cuda-ops/tests/cuda/test_cuda \
#     build-cuda-ops/tests/cuda/test_cuda_ops tests/cuda/device_run.sh /lib/x86_64-linux-gnu/libgomp.so.1 .devbin-ops/
# (.devbin-ops ignored through .git/info/exclude), then on the device, carrying .devbin-ops:
#   bash .devbin-ops/device_run.sh            # SAN='op/*/cuda' also runs compute-sanitizer
set -u
cd "$(dirname "$0")"
OUT=${OUT:-$PWD/cuda-logs}
mkdir -p "$OUT"
export LD_LIBRARY_PATH=$PWD:${LD_LIBRARY_PATH:-}  # a carried libgomp.so.1, if the machine has none
# libcublas.so.13 (the GEMM's optional cuBLAS backend): from the toolkit, else from the Python wheels.
if ldd ./test_ops | grep -q "libcublas.so.13 => not found"; then
  lib=$(find / -name libcublas.so.13 -not -path '/proc/*' 2>/dev/null | head -1)
  export LD_LIBRARY_PATH=$(dirname "$lib"):${LD_LIBRARY_PATH:-}
fi
ldd ./test_ops | grep "not found"
nvidia-smi -L
timeout "${T1:-120}" ./test_cuda > "$OUT/cuda.log" 2>&1; echo "test_cuda rc=$?"
grep -E "^\[doctest\] (test cases|assertions)" "$OUT/cuda.log"
grep -E "ERROR:" "$OUT/cuda.log" | cut -c1-300 | head -20
timeout "${T2:-300}" ./test_ops -tc='op/*/cuda,harness/cuda*' > "$OUT/ops.log" 2>&1; echo "test_ops (op/*/cuda) rc=$?"
grep -E "^\[doctest\] (test cases|assertions)" "$OUT/ops.log"
echo "--- failing test cases:"; grep "^TEST CASE:" "$OUT/ops.log" | awk '{print $3}' | sort | uniq -c
echo "--- errors (first of each kind):"; grep -E "ERROR:" "$OUT/ops.log" | cut -c1-300 | awk '!seen[substr($0,1,120)]++' | head -40
timeout "${T3:-300}" ./test_cuda_ops > "$OUT/ops_large.log" 2>&1; echo "test_cuda_ops rc=$?"
grep -E "^\[doctest\] (test cases|assertions)" "$OUT/ops_large.log"
grep -E "ERROR:" "$OUT/ops_large.log" | cut -c1-300 | head -30
if [ -n "${SAN:-}" ]; then
  timeout "${T4:-200}" compute-sanitizer --tool memcheck --error-exitcode 9 ./test_cuda > "$OUT/san_cuda.log" 2>&1; echo "memcheck test_cuda rc=$?"
  grep -E "ERROR SUMMARY" "$OUT/san_cuda.log"
  timeout "${T5:-300}" compute-sanitizer --tool memcheck --error-exitcode 9 ./test_ops -tc="$SAN" > "$OUT/san_ops.log" 2>&1; echo "memcheck test_ops rc=$?"
  grep -E "ERROR SUMMARY|^\[doctest\] test cases" "$OUT/san_ops.log"
  timeout "${T6:-120}" compute-sanitizer --tool racecheck --error-exitcode 9 ./test_ops -tc='op/sum/cuda,op/max/cuda,op/softmax/cuda,op/layer_norm/cuda,op/matmul/cuda,op/var/cuda' > "$OUT/race_ops.log" 2>&1
  echo "racecheck rc=$?"; grep -E "ERROR SUMMARY|RACECHECK SUMMARY|^\[doctest\] test cases" "$OUT/race_ops.log"
fi

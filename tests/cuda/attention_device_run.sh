#!/bin/bash
# The CUDA attention checks and benchmarks in one device call, plus the items progress-7.md lists as
# never run on a GPU (test_cuda_ops_large, the harness's strided-input pass, racecheck).
#
# Here (the build machine; the device machine lacks doctest, Google Benchmark and glibc of this build):
#   tests/cuda/attention_device_run.sh stage build-cuda-attn   # binaries + their libraries -> .devattn/
#   (.devattn/ is listed in .git/info/exclude)
# On the device, with `carry: [".devattn"]`:
#   bash .devattn/attention_device_run.sh                 # STAGES="tests bench torch san" by default
# Logs and bench.json land in $OUT; the tail of the output has the summary. Each binary runs through the
# carried ld-linux with --library-path (carried glibc/libstdc++/libgomp/libbenchmark/libcudart, the
# device's libcublas and driver), so nothing is installed there; under compute-sanitizer, see lib-extra.
set -u
if [ "${1:-}" = stage ]; then
  B=${2:?build dir}
  D=.devattn
  mkdir -p $D/bin $D/lib
  cp $B/tests/cuda/test_cuda_attention $B/tests/ops/test_ops $B/tests/cuda/test_cuda $B/tests/cuda/test_cuda_ops \
     $B/bench/bench_cuda_attention $D/bin/ && strip $D/bin/*
  for l in $(ldd $D/bin/* | awk '/=>/ {print $3}' | sort -u | grep -v -e libcublas -e libcuda.so); do cp -L "$l" $D/lib/; done
  cp -L /lib64/ld-linux-x86-64.so.2 $D/lib/
  # compute-sanitizer starts the target itself, with the device's own loader and glibc (newer than
  # this build's): it gets only the non-glibc libraries, on LD_LIBRARY_PATH.
  mkdir -p $D/lib-extra
  for l in $D/lib/*; do case $(basename $l) in ld-linux*|libc.so*|libm.so*|libdl.so*|libpthread.so*|librt.so*) ;; *) cp $l $D/lib-extra/ ;; esac; done
  cp "$0" bench/torch_sdpa_attention.py $D/
  du -sh $D
  exit 0
fi
cd "$(dirname "$0")"
OUT=${OUT:-$PWD/logs}; mkdir -p "$OUT"
cub=$(find / -name libcublas.so.13 -not -path '/proc/*' 2>/dev/null | head -1)
LP=$PWD/lib:$(dirname "${cub:-/nonexistent/x}"):${LD_LIBRARY_PATH:-}:/usr/local/nvidia/lib64:/usr/lib/x86_64-linux-gnu
run=(./lib/ld-linux-x86-64.so.2 --library-path "$LP")  # an array: timeout cannot run a shell function
nvidia-smi -L
S=${STAGES:-tests bench torch san}
summ() { grep -E "^\[doctest\] (test cases|assertions)" "$1"; grep -E "ERROR|FAILED" "$1" | cut -c1-300 | awk '!seen[substr($0,1,100)]++' | head -"${2:-30}"; }
if [[ $S == *tests* ]]; then
  timeout "${T1:-150}" "${run[@]}" bin/test_cuda_attention > "$OUT/attn.log" 2>&1; echo "test_cuda_attention rc=$?"; summ "$OUT/attn.log" 40
  timeout "${T2:-240}" "${run[@]}" bin/test_ops -tc='op/*/cuda,harness/cuda*' > "$OUT/ops.log" 2>&1; echo "test_ops op/*/cuda (with the strided pass) rc=$?"; summ "$OUT/ops.log"
  echo "--- failing test cases:"; grep "^TEST CASE:" "$OUT/ops.log" | awk '{print $3}' | sort | uniq -c
  timeout "${T3:-120}" "${run[@]}" bin/test_cuda > "$OUT/cuda.log" 2>&1; echo "test_cuda rc=$?"; summ "$OUT/cuda.log" 10
  timeout "${T4:-240}" "${run[@]}" bin/test_cuda_ops > "$OUT/ops_large.log" 2>&1; echo "test_cuda_ops (large) rc=$?"; summ "$OUT/ops_large.log"
fi
if [[ $S == *bench* ]]; then
  timeout "${T5:-240}" "${run[@]}" bin/bench_cuda_attention --benchmark_repetitions="${REPS:-5}" --benchmark_report_aggregates_only=true \
    --benchmark_out="$OUT/bench.json" --benchmark_out_format=json > "$OUT/bench.log" 2>&1; echo "bench rc=$?"
  grep -E "_median|ERROR|skipped" "$OUT/bench.log" | sed 's/ \+/ /g' | cut -c1-160
fi
if [[ $S == *torch* ]]; then
  if python3 -c "import torch" 2>/dev/null; then
    timeout "${T6:-180}" python3 torch_sdpa_attention.py > "$OUT/torch.log" 2>&1; echo "torch rc=$?"; tail -12 "$OUT/torch.log"
  else
    echo "no torch on this machine: torch SDPA baseline skipped"
  fi
fi
if [[ $S == *san* ]]; then
  CS=$(command -v compute-sanitizer || find / -name compute-sanitizer -type f -not -path '/proc/*' 2>/dev/null | head -1)
  export LD_LIBRARY_PATH=$PWD/lib-extra:$(dirname "${cub:-/nonexistent/x}"):${LD_LIBRARY_PATH:-}
  timeout "${T7:-200}" "$CS" --tool memcheck --error-exitcode 9 bin/test_cuda_attention > "$OUT/san_attn.log" 2>&1; echo "memcheck test_cuda_attention rc=$?"
  grep -E "ERROR SUMMARY|^\[doctest\] test cases" "$OUT/san_attn.log"
  timeout "${T8:-240}" "$CS" --tool racecheck --error-exitcode 9 bin/test_ops \
    -tc='op/attention_fused/cuda,op/attention_qkv/cuda,op/attention/cuda,op/sum/cuda,op/max/cuda,op/softmax/cuda,op/layer_norm/cuda,op/matmul/cuda,op/var/cuda' \
    > "$OUT/race_ops.log" 2>&1
  echo "racecheck rc=$?"; grep -E "ERROR SUMMARY|RACECHECK SUMMARY|^\[doctest\] test cases" "$OUT/race_ops.log"
fi

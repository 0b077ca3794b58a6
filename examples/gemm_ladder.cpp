// The GEMM teaching ladder, timed step by step: the same product C = A B through each variant of
// kernels/cpu/gemm.h, from the triple loop to the register-blocked SIMD microkernel, with the
// GFLOP/s of each and its speed-up over the step before. Read the variants in this order:
//
//   naive    kernels/cpu/gemm_naive.cpp      gemm_naive       one dot product per element of C
//   blocked  kernels/cpu/gemm_blocked.cpp    gemm_blocked     BLIS's jc/pc/ic cache blocks, no packing
//   packed   kernels/cpu/gemm_packed.cpp     gemm_packed      + A and B packed into micropanels, portable 4x8 kernel
//   simd     kernels/cpu/gemm_microkernel_avx512.cpp  sgemm_ukernel_avx512  + the 12x32 AVX-512 (or 6x16 AVX2) kernel
//   best     kernels/cpu/gemm.cpp            sgemm_run        + the no-pack path for small or skinny shapes
//
//   ./build/examples/gemm_ladder [--n 384] [--reps 3] [--threads 1]
//
// These figures are for looking, not for claims: the project's measured numbers come from
// bench/bench_gemm.cpp (Google Benchmark, medians, against a baseline in the same run; bench/NOTES.md).
// The program checks every variant's C against a double-precision product and exits 1 if one is wrong.
#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "kernels/cpu/cpu_features.h"
#include "kernels/cpu/gemm.h"
#include "tensor/random.h"

using vigt::cpu::GemmVariant;
using vigt::cpu::Trans;

namespace {

struct Step {
  const char* name;
  GemmVariant variant;
  const char* what;
};

double seconds_of(const std::vector<float>& a, const std::vector<float>& b, std::vector<float>& c, int64_t n, GemmVariant v) {
  const auto t0 = std::chrono::steady_clock::now();
  vigt::cpu::sgemm(Trans::no, Trans::no, n, n, n, 1.0f, a.data(), n, b.data(), n, 0.0f, c.data(), n, v);
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

int main(int argc, char** argv) {
  int64_t n = 384, reps = 3, threads = 1;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--n")) n = std::atoll(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--reps")) reps = std::atoll(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--threads")) threads = std::atoll(argv[i + 1]);
    else { std::fprintf(stderr, "gemm_ladder: unknown option %s (use --n N --reps R --threads T)\n", argv[i]); return 2; }
  }
  if (n < 1 || reps < 1 || threads < 1) { std::fprintf(stderr, "gemm_ladder: --n, --reps and --threads must be >= 1\n"); return 2; }
  // One thread by default: naive and blocked are single-threaded, so the ladder compares like with like.
  omp_set_num_threads(int(threads));

  vigt::Generator gen(7);
  std::vector<float> a(size_t(n * n)), b(size_t(n * n)), c(size_t(n * n));
  for (float& x : a) x = float(gen.next_double() * 2 - 1);
  for (float& x : b) x = float(gen.next_double() * 2 - 1);

  // The reference, in double, and per element the bound sum_p |a_ip| |b_pj| that scales its error.
  std::vector<double> ref(size_t(n * n), 0.0), mag(size_t(n * n), 0.0);
  for (int64_t i = 0; i < n; ++i)
    for (int64_t p = 0; p < n; ++p) {
      const double ai = a[size_t(i * n + p)];
      for (int64_t j = 0; j < n; ++j) {
        ref[size_t(i * n + j)] += ai * double(b[size_t(p * n + j)]);
        mag[size_t(i * n + j)] += std::fabs(ai * double(b[size_t(p * n + j)]));
      }
    }

  const Step steps[] = {
      {"naive", GemmVariant::naive, "triple loop, dot product per C element"},
      {"blocked", GemmVariant::blocked, "+ cache blocking (jc, pc, ic), no packing"},
      {"packed", GemmVariant::packed, "+ packed A/B micropanels, portable 4x8 kernel"},
      {"simd", GemmVariant::simd, "+ SIMD microkernel"},
      {"best", GemmVariant::best, "+ no-pack path for small/skinny shapes"},
  };
  const double flops = 2.0 * double(n) * double(n) * double(n);
  std::printf("C[%lld x %lld] = A B, float32, %lld thread(s), ISA %s, median of %lld runs\n", (long long)n, (long long)n,
              (long long)threads, vigt::cpu::isa_name(vigt::cpu::active_isa()), (long long)reps);
  std::printf("%-8s %10s %9s %9s %10s  %s\n", "variant", "ms", "GFLOP/s", "x prev", "max err", "what changed");
  bool all_ok = true;
  double prev = 0;
  for (const Step& s : steps) {
    std::vector<double> t;
    for (int64_t r = 0; r < reps; ++r) {
      std::fill(c.begin(), c.end(), NAN);  // beta = 0 must overwrite, never read
      t.push_back(seconds_of(a, b, c, n, s.variant));
    }
    std::sort(t.begin(), t.end());
    const double sec = t[t.size() / 2];
    // Float32 accumulation over n terms: |error| <= n * 2^-24 * sum |a||b| (the classic dot-product
    // bound, with one more unit for the final rounding); the SIMD kernels' FMAs only make it smaller.
    double worst = 0;
    bool ok = true;
    for (size_t e = 0; e < c.size(); ++e) {
      const double err = std::fabs(double(c[e]) - ref[e]);
      const double bound = double(n + 1) * std::ldexp(1.0, -24) * mag[e];
      worst = std::max(worst, err / std::max(mag[e], 1e-30));
      if (!(err <= bound)) ok = false;
    }
    all_ok = all_ok && ok;
    const double gflops = flops / sec / 1e9;
    char speedup[16] = "-";
    if (prev > 0) std::snprintf(speedup, sizeof speedup, "%.2f", prev / sec);
    std::printf("%-8s %10.2f %9.2f %9s %10.2e  %s%s\n", s.name, sec * 1e3, gflops, speedup, worst, s.what, ok ? "" : "  WRONG");
    prev = sec;
  }
  std::printf("max err = max |C - C_ref| / sum|a||b| per element (bound %.1e)\n", double(n + 1) * std::ldexp(1.0, -24));
  if (!all_ok) std::fprintf(stderr, "gemm_ladder: a variant's result is outside the float32 error bound\n");
  return all_ok ? 0 : 1;
}

// Attention two ways: composed from ops (matmul, softmax, matmul: autograd/ops/attention.cpp,
// attention_composed) and fused flash-style (autograd/ops/attention_fused.cpp over
// kernels/cpu/flash_attention.cpp). Same numbers, different memory: the composed graph keeps the
// [B, H, Lq, Lk] probability matrix for its backward, the fused op keeps one log-sum-exp per query
// row and recomputes the probabilities tile by tile (docs/derivations/attention.md).
//
//   ./build/examples/attention [--b 2] [--h 4] [--l 512] [--d 32] [--reps 3]
//
// Prints forward + backward time of each (median), what each saves for the backward, each one's
// error against a float64 composed reference, and checks the identity the fused backward rests on,
// rowsum(P * dP) = rowsum(dO * O). Exits 1 if the fused error is out of line with the composed one.
// (Timings here are for looking; measured claims come from bench/bench_attention.cpp, bench/NOTES.md.)
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "autograd/ops/attention_fused.h"
#include "autograd/ops/ops.h"
#include "tensor/random.h"

using namespace vigt;

namespace {

struct Run {
  Tensor out, dq, dk, dv;
  double seconds = 0;
};

// out = f(q, k, v); loss = sum(out * w), so dO = w; returns the output and the three gradients.
template <typename F>
Run forward_backward(F f, const Tensor& q0, const Tensor& k0, const Tensor& v0, const Tensor& w) {
  Tensor q = clone(q0), k = clone(k0), v = clone(v0);
  for (Tensor* t : {&q, &k, &v}) t->set_requires_grad(true);
  const auto t0 = std::chrono::steady_clock::now();
  Tensor out = f(q, k, v);
  backward(sum(mul(out, w)));
  Run r;
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  r.out = out.detach();
  r.dq = q.grad(), r.dk = k.grad(), r.dv = v.grad();
  return r;
}

double max_abs_diff(const Tensor& a, const Tensor& b) {
  NoGradGuard no_grad;
  return max(abs(sub(to_dtype(a, DType::f64), to_dtype(b, DType::f64)))).item();
}

double worst_error(const Run& r, const Run& ref) {
  return std::max({max_abs_diff(r.out, ref.out), max_abs_diff(r.dq, ref.dq), max_abs_diff(r.dk, ref.dk), max_abs_diff(r.dv, ref.dv)});
}

}  // namespace

int main(int argc, char** argv) {
  int64_t B = 2, H = 4, L = 512, D = 32, reps = 3;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--b")) B = std::atoll(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--h")) H = std::atoll(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--l")) L = std::atoll(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--d")) D = std::atoll(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--reps")) reps = std::atoll(argv[i + 1]);
    else { std::fprintf(stderr, "attention: unknown option %s (use --b --h --l --d --reps)\n", argv[i]); return 2; }
  }
  if (B < 1 || H < 1 || L < 1 || D < 1 || reps < 1) { std::fprintf(stderr, "attention: every size must be >= 1\n"); return 2; }
  Generator gen(3);
  const Tensor q = normal({B, H, L, D}, 0, 1, DType::f32, gen), k = normal({B, H, L, D}, 0, 1, DType::f32, gen);
  const Tensor v = normal({B, H, L, D}, 0, 1, DType::f32, gen), w = normal({B, H, L, D}, 0, 1, DType::f32, gen);

  auto composed = [](const Tensor& a, const Tensor& b, const Tensor& c) { return attention_composed(a, b, c); };
  auto fused = [](const Tensor& a, const Tensor& b, const Tensor& c) { return attention_fused(a, b, c); };
  auto timed = [&](auto f, const char* name) {
    std::vector<double> t;
    Run r;
    for (int64_t i = 0; i < reps; ++i) {
      r = forward_backward(f, q, k, v, w);
      t.push_back(r.seconds);
    }
    std::sort(t.begin(), t.end());
    r.seconds = t[t.size() / 2];
    std::printf("  %-9s forward+backward %8.2f ms\n", name, r.seconds * 1e3);
    return r;
  };
  std::printf("attention q, k, v [%lld, %lld, %lld, %lld] float32, median of %lld runs\n", (long long)B, (long long)H, (long long)L,
              (long long)D, (long long)reps);
  const Run c = timed(composed, "composed");
  const Run f = timed(fused, "fused");
  std::printf("  fused / composed time: %.2f\n", f.seconds / c.seconds);
  std::printf("  saved for the backward besides q, k, v, out: composed P [B,H,Lq,Lk] = %.1f MiB, fused LSE [B,H,Lq] = %.1f KiB\n",
              double(B * H * L * L) * 4 / (1 << 20), double(B * H * L) * 4 / 1024);

  // The float64 reference: the definition, composed, in double.
  const Run ref = forward_backward(composed, to_dtype(q, DType::f64), to_dtype(k, DType::f64), to_dtype(v, DType::f64), to_dtype(w, DType::f64));
  const double err_c = worst_error(c, ref), err_f = worst_error(f, ref);
  std::printf("  max |error| vs float64 (output and dq, dk, dv): composed %.2e, fused %.2e\n", err_c, err_f);

  // The identity behind the fused backward: with dP = dO V^T, sum_j P_ij dP_ij = dO_i . O_i, so D can
  // be formed from the output alone, without P (checked here in float64 on the composed pieces).
  {
    NoGradGuard no_grad;
    const Tensor q64 = to_dtype(q, DType::f64), k64 = to_dtype(k, DType::f64), v64 = to_dtype(v, DType::f64), do64 = to_dtype(w, DType::f64);
    const Tensor p = softmax(mul(matmul(q64, transpose(k64, 2, 3)), 1.0 / std::sqrt(double(D))), 3);
    const Tensor o = matmul(p, v64);
    const Tensor dp = matmul(do64, transpose(v64, 2, 3));
    const double gap = max_abs_diff(sum(mul(p, dp), {3}), sum(mul(do64, o), {3}));
    std::printf("  rowsum(P * dP) - rowsum(dO * O): max %.2e (float64)\n", gap);
    // Both sides are sums of Lk (resp. Dv) float64 products of O(1) values: a few 1e-16 each.
    if (!(gap < 1e-10)) { std::fprintf(stderr, "attention: the D identity does not hold (%g)\n", gap); return 1; }
  }
  // tests/ops/test_attention_fused.cpp holds the fused op to 2x (forward) / 3x (backward) the composed
  // float32 error; here, on one random case, 4x plus a floor of 1e-5 for a lucky composed run.
  const bool ok = err_f <= 4 * err_c + 1e-5;
  if (!ok) std::fprintf(stderr, "attention: fused error %.3g is out of line with the composed %.3g\n", err_f, err_c);
  return ok ? 0 : 1;
}

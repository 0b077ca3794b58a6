// Derivation: docs/derivations/adamw.md
#include "kernels/cpu/adamw.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "kernels/cpu/adamw_internal.h"
#include "kernels/cpu/cpu_features.h"

namespace vigt::cpu {

void adamw_update(const AdamWStep& s, const Tensor& param, const Tensor& grad, const Tensor& exp_avg, const Tensor& exp_avg_sq) {
  for (const Tensor* t : {&param, &grad, &exp_avg, &exp_avg_sq}) {
    if (t->dtype() != DType::f32 || !t->is_contiguous() || t->shape() != param.shape())
      throw std::invalid_argument("adamw_update: every tensor must be contiguous f32 of shape " + shape_str(param.shape()));
  }
  if (s.step < 1) throw std::invalid_argument("adamw_update: step counts from 1");
  const float decay = float(1.0 - s.lr * s.weight_decay);
  const float b1 = float(s.beta1), one_minus_b1 = float(1.0 - s.beta1);
  const float b2 = float(s.beta2), one_minus_b2 = float(1.0 - s.beta2);
  const double bias_correction1 = 1.0 - std::pow(s.beta1, double(s.step));
  const double bias_correction2 = 1.0 - std::pow(s.beta2, double(s.step));
  const float neg_step_size = float(-(s.lr / bias_correction1));
  const float bc2_sqrt = float(std::sqrt(bias_correction2));
  const float eps = float(s.eps);
  float* p = param.data<float>();
  const float* g = grad.data<float>();
  float* m = exp_avg.data<float>();
  float* v = exp_avg_sq.data<float>();
  const int64_t n = param.numel();
  if (active_isa() == Isa::avx512) {
    const adamw_detail::AdamWConstants c{decay, b1, one_minus_b1, b2, one_minus_b2, neg_step_size, bc2_sqrt, eps};
    // Chunks of whole cache lines per thread; the split does not change any element's result.
    constexpr int64_t kChunk = 16384;
    const int64_t chunks = (n + kChunk - 1) / kChunk;
#pragma omp parallel for schedule(static) if (n > 65536)
    for (int64_t k = 0; k < chunks; ++k) {
      const int64_t i = k * kChunk, len = std::min(kChunk, n - i);
      adamw_detail::update_avx512(c, p + i, g + i, m + i, v + i, len);
    }
  } else {
#pragma omp parallel for schedule(static) if (n > 65536)
    for (int64_t i = 0; i < n; ++i) {
      // One rounding per PyTorch kernel call, in its order (no contraction into FMAs: the base
      // library is built without -mfma, so there is no FMA instruction to contract into).
      float pi = p[i] * decay;
      float mi = m[i] * b1;
      mi = mi + one_minus_b1 * g[i];
      float vi = v[i] * b2;
      vi = vi + one_minus_b2 * g[i] * g[i];
      const float denom = std::sqrt(vi) / bc2_sqrt + eps;
      pi = pi + neg_step_size * mi / denom;
      p[i] = pi;
      m[i] = mi;
      v[i] = vi;
    }
  }
  param.bump_version();
  exp_avg.bump_version();
  exp_avg_sq.bump_version();
}

}  // namespace vigt::cpu

#include "nn/init.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "autograd/grad_mode.h"

namespace vigt::nn::init {

std::pair<int64_t, int64_t> fans(const Tensor& w) {
  if (w.dim() < 2) throw std::invalid_argument("init: fan in/out needs a tensor of at least 2 dims, got " + shape_str(w.shape()));
  int64_t receptive = 1;
  for (int64_t d = 2; d < w.dim(); ++d) receptive *= w.shape()[d];
  return {w.shape()[1] * receptive, w.shape()[0] * receptive};
}

void zeros_(const Tensor& t) { fill(t, 0.0); }
void ones_(const Tensor& t) { fill(t, 1.0); }
void constant_(const Tensor& t, double value) { fill(t, value); }
void normal_(const Tensor& t, double mean, double stddev, Generator& gen) { vigt::normal_(t, mean, stddev, gen); }
void uniform_(const Tensor& t, double low, double high, Generator& gen) { vigt::uniform_(t, low, high, gen); }

namespace {
double normal_cdf(double x) { return 0.5 * std::erfc(-x / std::sqrt(2.0)); }
// Inverse of the standard normal CDF: Acklam's rational approximation (rel. error 1.15e-9), then
// two Newton steps on the exact CDF to reach double precision.
double normal_quantile(double p) {
  static const double a[] = {-3.969683028665376e+01, 2.209460984245205e+02, -2.759285104469687e+02, 1.383577518672690e+02, -3.066479806614716e+01, 2.506628277459239e+00};
  static const double b[] = {-5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02, 6.680131188771972e+01, -1.328068155288572e+01};
  static const double c[] = {-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e+00, -2.549732539343734e+00, 4.374664141464968e+00, 2.938163982698783e+00};
  static const double d[] = {7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00, 3.754408661907416e+00};
  double x;
  if (p < 0.02425) {
    const double q = std::sqrt(-2 * std::log(p));
    x = (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) / ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1);
  } else if (p > 1 - 0.02425) {
    const double q = std::sqrt(-2 * std::log(1 - p));
    x = -(((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) / ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1);
  } else {
    const double q = p - 0.5, r = q * q;
    x = (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5]) * q / (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1);
  }
  for (int i = 0; i < 2; ++i) {
    const double pdf = std::exp(-0.5 * x * x) / std::sqrt(2 * M_PI);
    if (pdf > 0) x -= (normal_cdf(x) - p) / pdf;
  }
  return x;
}
}  // namespace

void trunc_normal_(const Tensor& t, double mean, double stddev, double a, double b, Generator& gen) {
  if (!(a < b)) throw std::invalid_argument("trunc_normal_: need a < b");
  const double lo = normal_cdf((a - mean) / stddev), hi = normal_cdf((b - mean) / stddev);
  Tensor u = empty(t.shape(), DType::f64);
  vigt::uniform_(u, lo, hi, gen);
  double* p = u.data<double>();
  for (int64_t i = 0; i < u.numel(); ++i) p[i] = std::clamp(mean + stddev * normal_quantile(p[i]), a, b);
  copy_into(t, u);
}

void xavier_uniform_(const Tensor& w, Generator& gen, double gain) {
  auto [fan_in, fan_out] = fans(w);
  const double bound = gain * std::sqrt(6.0 / double(fan_in + fan_out));
  vigt::uniform_(w, -bound, bound, gen);
}

void kaiming_uniform_default_(const Tensor& w, Generator& gen) {
  // gain = sqrt(2 / (1 + a^2)) with a = sqrt(5) -> sqrt(1/3); bound = sqrt(3) * gain / sqrt(fan_in).
  const double bound = 1.0 / std::sqrt(double(fans(w).first));
  vigt::uniform_(w, -bound, bound, gen);
}

void bias_default_(const Tensor& bias, int64_t fan_in, Generator& gen) {
  const double bound = fan_in > 0 ? 1.0 / std::sqrt(double(fan_in)) : 0.0;
  vigt::uniform_(bias, -bound, bound, gen);
}

}  // namespace vigt::nn::init

// Initialisers: torch.nn.init's fan rules and distributions (bounds and moments), reproducible.
#include <doctest/doctest.h>

#include <cmath>

#include "nn/init.h"
#include "nn/layers.h"

using namespace vigt;

namespace {
struct Moments { double mean, stddev, lo, hi; };
Moments moments(const Tensor& t) {
  const auto v = to_vector(t);
  double m = 0, s = 0, lo = 1e300, hi = -1e300;
  for (double x : v) { m += x; lo = std::min(lo, x); hi = std::max(hi, x); }
  m /= double(v.size());
  for (double x : v) s += (x - m) * (x - m);
  return {m, std::sqrt(s / double(v.size())), lo, hi};
}
}  // namespace

TEST_CASE("init/fans follow torch's rule") {
  CHECK(nn::init::fans(empty({64, 32})) == std::pair<int64_t, int64_t>{32, 64});
  CHECK(nn::init::fans(empty({16, 3, 14, 14})) == std::pair<int64_t, int64_t>{3 * 196, 16 * 196});
  CHECK_THROWS_AS(nn::init::fans(empty({5})), std::invalid_argument);
}

TEST_CASE("init/distributions have the documented bounds and moments") {
  // 2^18 draws: standard errors of the mean / std are ~0.2 % of the scale; 1 % tolerances.
  Generator gen(3);
  Tensor w = empty({512, 512});
  nn::init::kaiming_uniform_default_(w, gen);  // U(-1/sqrt(512), 1/sqrt(512))
  Moments m = moments(w);
  const double b = 1 / std::sqrt(512.0);
  CHECK(m.lo >= -b);
  CHECK(m.hi <= b);
  CHECK(m.stddev == doctest::Approx(b / std::sqrt(3.0)).epsilon(0.01));
  nn::init::xavier_uniform_(w, gen);  // U(+-sqrt(6 / 1024))
  m = moments(w);
  CHECK(m.hi <= std::sqrt(6.0 / 1024));
  CHECK(m.stddev == doctest::Approx(std::sqrt(6.0 / 1024) / std::sqrt(3.0)).epsilon(0.01));
  nn::init::trunc_normal_(w, 0, 0.02, -0.04, 0.04, gen);  // truncated at 2 sigma
  m = moments(w);
  CHECK(m.lo >= -0.04);
  CHECK(m.hi <= 0.04);
  // The std of N(0,1) truncated to [-2, 2] is 0.8796.
  CHECK(m.stddev == doctest::Approx(0.02 * 0.8796).epsilon(0.01));
  CHECK(std::abs(m.mean) < 0.02 * 0.01);
  nn::init::normal_(w, 1.0, 0.5, gen);
  m = moments(w);
  CHECK(m.mean == doctest::Approx(1.0).epsilon(0.01));
  CHECK(m.stddev == doctest::Approx(0.5).epsilon(0.01));
}

TEST_CASE("init/layers initialise as torch.nn does and reproducibly") {
  Generator g1(9), g2(9);
  nn::Linear a(100, 10, true, g1), b(100, 10, true, g2);
  CHECK(to_vector(a.weight) == to_vector(b.weight));
  CHECK(moments(a.bias).hi <= 0.1);  // U(+-1/sqrt(fan_in))
  nn::ResidualFullyConnected r(16, g1);
  CHECK(moments(r.fc2->weight).hi == 0.0);  // ConvONet: fc_1 starts at zero
  CHECK(moments(r.fc2->weight).lo == 0.0);
  nn::MultiheadAttention mha(64, 4, g1);
  CHECK(moments(mha.in_proj_bias).hi == 0.0);
  CHECK(moments(mha.in_proj_weight).hi <= std::sqrt(6.0 / (64 + 192)));
  CHECK_THROWS_AS(nn::MultiheadAttention(64, 5, g1), std::invalid_argument);
}

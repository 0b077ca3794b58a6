// The counter-based generator: reproducible, thread-count independent, statistically sane.
#include <doctest/doctest.h>
#include <omp.h>

#include <cmath>

#include "tensor/random.h"
#include "tensor/view.h"

using namespace vigt;

TEST_CASE("random/philox known answer") {
  // Known-answer vector from the Random123 distribution (kat_vectors: philox4x32_10, ctr=0, key=0).
  auto r = philox4x32(0, 0);
  CHECK(r[0] == 0x6627e8d5u);
  CHECK(r[1] == 0xe169c58du);
  CHECK(r[2] == 0xbc57ac4cu);
  CHECK(r[3] == 0x9b00dbd8u);
}

TEST_CASE("random/same seed same numbers, any thread count") {
  const int saved = omp_get_max_threads();
  omp_set_num_threads(1);
  Generator g1(42);
  Tensor a = normal({300000}, 0, 1, DType::f32, g1);
  omp_set_num_threads(2);
  Generator g2(42);
  Tensor b = normal({300000}, 0, 1, DType::f32, g2);
  omp_set_num_threads(saved);
  CHECK(to_vector(a) == to_vector(b));
  Generator g3(43);
  const std::vector<double> va = to_vector(a);
  CHECK(to_vector(normal({16}, 0, 1, DType::f32, g3)) != std::vector<double>(va.begin(), va.begin() + 16));
}

TEST_CASE("random/state resumes the stream") {
  Generator g(7);
  Tensor first = uniform({10}, 0, 1, DType::f64, g);
  const uint64_t off = g.offset();
  Tensor second = uniform({10}, 0, 1, DType::f64, g);
  Generator h(0);
  h.set_state(7, off);
  CHECK(to_vector(uniform({10}, 0, 1, DType::f64, h)) == to_vector(second));
  CHECK(to_vector(first) != to_vector(second));
}

TEST_CASE("random/moments") {
  // n = 2^20 draws: the standard error of the mean is 1/sqrt(n) ~ 1e-3 (N(0,1)) and 0.29e-3 (U(0,1));
  // 5 standard errors keep the test from flaking while still catching a wrong transform.
  Generator g(1);
  const auto n = std::vector<double>(to_vector(normal({1 << 20}, 2.0, 3.0, DType::f64, g)));
  double m = 0, v = 0;
  for (double x : n) m += x;
  m /= double(n.size());
  for (double x : n) v += (x - m) * (x - m);
  v /= double(n.size());
  CHECK(std::abs(m - 2.0) < 5 * 3.0 / 1024);
  CHECK(std::abs(std::sqrt(v) - 3.0) < 0.01);
  const auto u = to_vector(uniform({1 << 20}, -1.0, 1.0, DType::f32, g));
  double um = 0, lo = 1, hi = -1;
  for (double x : u) { um += x; lo = std::min(lo, x); hi = std::max(hi, x); }
  CHECK(std::abs(um / double(u.size())) < 5 * 2 * 0.29e-3);
  CHECK(lo >= -1.0);
  CHECK(hi < 1.0);
}

TEST_CASE("random/fills views in logical order") {
  Tensor base = zeros({4, 4});
  Tensor v = view::transpose(base, 0, 1);
  Generator g(5);
  uniform_(v, 0, 1, g);
  Generator h(5);
  Tensor ref = uniform({4, 4}, 0, 1, DType::f32, h);
  CHECK(to_vector(contiguous_copy(v)) == to_vector(ref));
}

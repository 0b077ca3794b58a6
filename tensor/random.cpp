#include "tensor/random.h"

#include <cmath>

namespace vigt {

std::array<uint32_t, 4> philox4x32(uint64_t key, uint64_t counter) {
  constexpr uint32_t kM0 = 0xD2511F53u, kM1 = 0xCD9E8D57u, kW0 = 0x9E3779B9u, kW1 = 0xBB67AE85u;
  uint32_t c0 = uint32_t(counter), c1 = uint32_t(counter >> 32), c2 = 0, c3 = 0;
  uint32_t k0 = uint32_t(key), k1 = uint32_t(key >> 32);
  for (int round = 0; round < 10; ++round) {
    const uint64_t p0 = uint64_t(kM0) * c0, p1 = uint64_t(kM1) * c2;
    const uint32_t n0 = uint32_t(p1 >> 32) ^ c1 ^ k0, n2 = uint32_t(p0 >> 32) ^ c3 ^ k1;
    c1 = uint32_t(p1);
    c3 = uint32_t(p0);
    c0 = n0;
    c2 = n2;
    k0 += kW0;
    k1 += kW1;
  }
  return {c0, c1, c2, c3};
}

namespace {
// 53 random bits -> [0, 1)
inline double to_unit(uint32_t hi, uint32_t lo) {
  return double((uint64_t(hi) << 21) ^ (uint64_t(lo) >> 11)) * (1.0 / 9007199254740992.0);
}

template <typename T, typename Draw>
void fill_random(const Tensor& t, Generator& gen, Draw draw) {
  // Written contiguously in row-major order so element i of the *logical* tensor gets counter
  // first + i, whatever the strides; then copied into place if t is a view.
  Tensor out = t.is_contiguous() ? t : empty(t.shape(), t.dtype());
  T* p = out.data<T>();
  const int64_t n = out.numel();
  const uint64_t first = gen.reserve(uint64_t(n));
  const uint64_t key = gen.seed();
#pragma omp parallel for schedule(static) if (n > 65536)
  for (int64_t i = 0; i < n; ++i) p[i] = T(draw(philox4x32(key, first + uint64_t(i))));
  if (!out.is_same(t)) copy_into(t, out);
  else t.bump_version();
}

template <typename Draw>
void fill_floating(const Tensor& t, Generator& gen, const char* op, Draw draw) {
  if (t.device() != Device::cpu) {
    Tensor host = empty(t.shape(), t.dtype());
    fill_floating(host, gen, op, draw);
    copy_into(t, host);
    return;
  }
  VIGT_DISPATCH_FLOATING(t.dtype(), op, [&] { fill_random<scalar_t>(t, gen, draw); });
}
}  // namespace

double Generator::next_double() {
  auto r = philox4x32(seed_, reserve(1));
  return to_unit(r[0], r[1]);
}

uint64_t Generator::next_u64() {
  auto r = philox4x32(seed_, reserve(1));
  return (uint64_t(r[0]) << 32) | r[1];
}

Generator& default_generator() {
  static Generator gen(0);
  return gen;
}

void manual_seed(uint64_t seed) { default_generator().set_state(seed, 0); }

void uniform_(const Tensor& t, double low, double high, Generator& gen) {
  fill_floating(t, gen, "uniform_", [low, high](std::array<uint32_t, 4> r) { return low + (high - low) * to_unit(r[0], r[1]); });
}

void normal_(const Tensor& t, double mean, double stddev, Generator& gen) {
  fill_floating(t, gen, "normal_", [mean, stddev](std::array<uint32_t, 4> r) {
    // Box-Muller; 1 - u keeps the log's argument in (0, 1].
    const double u1 = 1.0 - to_unit(r[0], r[1]), u2 = to_unit(r[2], r[3]);
    return mean + stddev * std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
  });
}

Tensor uniform(const Shape& shape, double low, double high, DType dtype, Generator& gen) {
  Tensor t = empty(shape, dtype);
  uniform_(t, low, high, gen);
  return t;
}

Tensor normal(const Shape& shape, double mean, double stddev, DType dtype, Generator& gen) {
  Tensor t = empty(shape, dtype);
  normal_(t, mean, stddev, gen);
  return t;
}

}  // namespace vigt

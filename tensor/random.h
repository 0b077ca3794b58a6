#pragma once
// A counter-based random generator (Philox-4x32-10, Salmon et al. 2011).
//
// Element i of a draw is a pure function of (seed, offset + i), so a tensor of random numbers is
// the same whether one thread or sixteen fill it, and a generator's whole state is two integers -
// which is what a checkpoint needs to resume a run bit for bit.
#include <array>
#include <cstdint>

#include "tensor/tensor.h"

namespace vigt {

std::array<uint32_t, 4> philox4x32(uint64_t key, uint64_t counter);

class Generator {
 public:
  explicit Generator(uint64_t seed = 0) : seed_(seed) {}
  uint64_t seed() const { return seed_; }
  uint64_t offset() const { return offset_; }
  void set_state(uint64_t seed, uint64_t offset) { seed_ = seed; offset_ = offset; }
  // Reserves n counters; returns the first. Each drawn element uses one counter.
  uint64_t reserve(uint64_t n) { const uint64_t first = offset_; offset_ += n; return first; }
  // One uniform double in [0, 1) (for scalar decisions on the host, e.g. data augmentation).
  double next_double();
  uint64_t next_u64();

 private:
  uint64_t seed_;
  uint64_t offset_ = 0;
};

Generator& default_generator();
void manual_seed(uint64_t seed);

// In-place fills (bump the version); f32 and f64 tensors, any strides.
void uniform_(const Tensor& t, double low, double high, Generator& gen = default_generator());
void normal_(const Tensor& t, double mean, double stddev, Generator& gen = default_generator());

Tensor uniform(const Shape& shape, double low, double high, DType dtype = DType::f32, Generator& gen = default_generator());
Tensor normal(const Shape& shape, double mean, double stddev, DType dtype = DType::f32, Generator& gen = default_generator());

}  // namespace vigt

#pragma once
// Division by a divisor fixed at launch, as one multiply-high, an add and a shift (Granlund &
// Montgomery 1994, "Division by invariant integers using multiplication"; PyTorch's IntDivider).
//
// Why: the strided index calculator (kernels/cuda/launch.cuh) turns each element's linear index into
// one coordinate per merged dim, a `/` and a `%` each. The GPU has no integer divide: a 64-bit `/` is
// a software routine of some 40-70 instructions, paid per element per dim by every elementwise, copy,
// cast and reduction kernel on a strided or broadcast view. While every index fits in 31 bits the
// quotient is exact with these three instructions.
//
// Plain C++ for the host (the magic number is made there, and tests/kernels/test_int_divider.cpp
// checks it against `/` and `%`), __host__ __device__ under nvcc.
#include <cstdint>
#include <stdexcept>

#if defined(__CUDACC__)
#define VIGT_HOST_DEVICE __host__ __device__ __forceinline__
#else
#define VIGT_HOST_DEVICE inline
#endif

namespace vigt::cuda::detail {

// Numerators must be < 2^31 (so t + n below cannot wrap); divisors 1 <= d <= 2^31.
struct IntDivider {
  uint32_t divisor = 1;
  uint32_t magic = 1;  // 2^32 * (2^shift - d) / d + 1, which is < 2^32 for every d above
  uint32_t shift = 0;  // ceil(log2(d))

  IntDivider() = default;
  explicit IntDivider(uint64_t d) {
    if (d < 1 || d > (uint64_t(1) << 31)) throw std::invalid_argument("kernels/cuda/int_divider.h: divisor must be in [1, 2^31]");
    divisor = uint32_t(d);
    shift = 0;
    while ((uint64_t(1) << shift) < d) ++shift;
    magic = uint32_t(((uint64_t(1) << 32) * ((uint64_t(1) << shift) - d)) / d + 1);
  }

  // floor(n / divisor): with m = magic, floor(n * m / 2^32) + n = floor(n * 2^shift / d) up to an error
  // the shift removes exactly (the paper's Theorem 4.2 with N = 32 and n < 2^31).
  VIGT_HOST_DEVICE uint32_t quotient(uint32_t n) const {
#if defined(__CUDA_ARCH__)
    const uint32_t t = __umulhi(n, magic);
#else
    const uint32_t t = uint32_t((uint64_t(n) * magic) >> 32);
#endif
    return (t + n) >> shift;
  }
};

}  // namespace vigt::cuda::detail

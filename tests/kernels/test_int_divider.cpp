// The CUDA index calculator's divider (kernels/cuda/int_divider.h) on the host: the same code the
// kernels run (only __umulhi becomes a 64-bit product), checked against `/` on the edges of its range,
// on random pairs and exhaustively for small numerators.
#include <doctest/doctest.h>

#include <cstdint>
#include <random>

#include "kernels/cuda/int_divider.h"

using vigt::cuda::detail::IntDivider;

namespace {

constexpr uint32_t kMaxNumerator = (uint32_t(1) << 31) - 1;

// Counts the numerators whose quotient or remainder differ from the hardware's.
int64_t mismatches(uint64_t d, const std::vector<uint32_t>& numerators) {
  const IntDivider div(d);
  int64_t bad = 0;
  for (uint32_t n : numerators) {
    const uint32_t q = div.quotient(n);
    bad += q != n / d || n - q * div.divisor != n % d;
  }
  return bad;
}

}  // namespace

TEST_CASE("int_divider/quotients equal integer division at the range's edges") {
  std::vector<uint64_t> divisors;
  for (uint64_t d = 1; d <= 1000; ++d) divisors.push_back(d);
  for (int s = 1; s <= 31; ++s)
    for (int64_t e : {-1, 0, 1}) divisors.push_back((uint64_t(1) << s) + e);
  for (uint64_t d : {uint64_t(3) * 256 * 256, uint64_t(300000), uint64_t(1878), uint64_t(2147483647)}) divisors.push_back(d);
  std::vector<uint32_t> numerators = {0, 1, 2, 3, kMaxNumerator, kMaxNumerator - 1};
  for (int s = 1; s < 31; ++s)
    for (int64_t e : {-1, 0, 1}) numerators.push_back(uint32_t((int64_t(1) << s) + e));
  for (uint64_t d : divisors) {
    if (d > (uint64_t(1) << 31)) continue;
    std::vector<uint32_t> ns = numerators;
    for (uint64_t k : {uint64_t(1), uint64_t(2), uint64_t(1000), kMaxNumerator / d})  // multiples of d and their neighbours
      for (int64_t e : {-1, 0, 1}) {
        const int64_t n = int64_t(k * d) + e;
        if (n >= 0 && n <= kMaxNumerator) ns.push_back(uint32_t(n));
      }
    CAPTURE(d);
    CHECK(mismatches(d, ns) == 0);
  }
}

TEST_CASE("int_divider/random numerators and divisors, and every small numerator") {
  std::mt19937_64 rng(5);
  std::uniform_int_distribution<uint32_t> num(0, kMaxNumerator);
  std::uniform_int_distribution<int> bits(1, 31);
  for (int i = 0; i < 2000; ++i) {
    const uint64_t d = 1 + (rng() % (uint64_t(1) << bits(rng)));
    std::vector<uint32_t> ns(200);
    for (uint32_t& n : ns) n = num(rng);
    CAPTURE(d);
    CHECK(mismatches(d, ns) == 0);
  }
  std::vector<uint32_t> small(uint32_t(1) << 20);
  for (uint32_t n = 0; n < small.size(); ++n) small[n] = n;
  for (uint64_t d : {3, 7, 19, 313, 1024 * 1024 - 1}) {
    CAPTURE(d);
    CHECK(mismatches(d, small) == 0);
  }
}

TEST_CASE("int_divider/rejects divisors outside [1, 2^31]") {
  CHECK_THROWS_WITH_AS(IntDivider(0), doctest::Contains("divisor must be in [1, 2^31]"), std::invalid_argument);
  CHECK_THROWS_AS(IntDivider((uint64_t(1) << 31) + 1), std::invalid_argument);
  CHECK(IntDivider(uint64_t(1) << 31).quotient(kMaxNumerator) == 0);
}

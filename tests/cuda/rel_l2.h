// ||got - want|| / ||want|| over all elements (either device), the CUDA tests' one distance between
// a result and its reference.
#pragma once

#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "tensor/tensor.h"

namespace vigt::test {

inline double rel_l2(const Tensor& got, const Tensor& want) {
  const std::vector<double> a = to_vector(got), b = to_vector(want);
  REQUIRE(a.size() == b.size());
  double num = 0, den = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    num += (a[i] - b[i]) * (a[i] - b[i]);
    den += b[i] * b[i];
  }
  return std::sqrt(num / std::max(den, 1e-300));
}

}  // namespace vigt::test

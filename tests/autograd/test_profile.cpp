// VIGT_PROFILE=shapes (this binary runs with it set, tests/autograd/CMakeLists.txt): the linear layers'
// products and the convolutions get one row per shape, forward and backward.
#include <doctest/doctest.h>

#include <algorithm>
#include <string>

#include "autograd/ops/ops.h"
#include "autograd/profile.h"

using namespace vigt;

namespace {
const profile::ProfileRow* find_row(const std::vector<profile::ProfileRow>& rows, const std::string& name) {
  auto it = std::find_if(rows.begin(), rows.end(), [&](const profile::ProfileRow& r) { return r.name == name; });
  return it == rows.end() ? nullptr : &*it;
}
}  // namespace

TEST_CASE("profile/VIGT_PROFILE=shapes gives each product shape its own row") {
  REQUIRE(profile::enabled());
  REQUIRE(profile::by_shape());
  Tensor w = full({5, 4}, 0.5), b = full({5}, 0.1);
  w.set_requires_grad();
  for (int i = 0; i < 3; ++i) backward(sum(linear(full({2, 3, 4}, 1.0), w, b)));  // M = 6 rows
  backward(sum(linear(full({7, 4}, 1.0), w, b)));
  const auto rows = profile::rows();
  const profile::ProfileRow* six = find_row(rows, "linear [6 x 5 x 4]");
  const profile::ProfileRow* seven = find_row(rows, "linear [7 x 5 x 4]");
  REQUIRE(six != nullptr);
  REQUIRE(seven != nullptr);
  CHECK(six->calls == 3);
  CHECK(seven->calls == 1);
  CHECK(six->flops == doctest::Approx(3 * 2.0 * 6 * 5 * 4));
  // The weight gradient is [out x in x M]; x needs no gradient here, so there is no dx row.
  const profile::ProfileRow* dw = find_row(rows, "linear_backward/dw [5 x 4 x 6]");
  REQUIRE(dw != nullptr);
  CHECK(dw->calls == 3);
  CHECK(find_row(rows, "linear_backward/dx [6 x 4 x 5]") == nullptr);
}

TEST_CASE("profile/VIGT_PROFILE=shapes names a convolution's input, output channels, kernel and stride") {
  Tensor w = full({8, 3, 3, 3}, 0.1);
  w.set_requires_grad();
  backward(sum(conv2d(full({2, 3, 10, 12}, 1.0), w, Tensor(), {2, 2}, {1, 1})));
  const auto rows = profile::rows();
  CHECK(find_row(rows, "conv2d [2 x 3 x 10 x 12] -> 8, 3x3 s2") != nullptr);
  CHECK(find_row(rows, "conv2d_backward/by_shape [2 x 3 x 10 x 12] -> 8, 3x3 s2") != nullptr);
  CHECK(find_row(rows, "conv2d_backward") != nullptr);  // the engine's own row stays
}

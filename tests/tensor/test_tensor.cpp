// Views never copy, strides say where each element lives, contiguity is tracked, copies convert.
#include <doctest/doctest.h>

#include <cmath>

#include "tensor/half.h"
#include "tensor/tensor.h"
#include "tensor/view.h"

using namespace vigt;

TEST_CASE("tensor/creation") {
  Tensor t = arange(0, 6, 1, DType::f32);
  CHECK(t.shape() == Shape{6});
  CHECK(to_vector(t) == std::vector<double>{0, 1, 2, 3, 4, 5});
  Tensor z = zeros({2, 3}, DType::i64);
  CHECK(z.strides() == Shape{3, 1});
  CHECK(to_vector(z) == std::vector<double>(6, 0.0));
  Tensor f = full({2, 2}, 2.5, DType::f64);
  CHECK(to_vector(f) == std::vector<double>(4, 2.5));
  CHECK(scalar_tensor(3.0).dim() == 0);
  CHECK(scalar_tensor(3.0).item() == 3.0);
  CHECK_THROWS_WITH_AS(empty({2, -1}), doctest::Contains("negative"), std::invalid_argument);
  CHECK_THROWS_AS(from_vector({1, 2, 3}, {2, 2}), std::invalid_argument);
}

TEST_CASE("tensor/views share storage") {
  Tensor t = arange(0, 24, 1, DType::f32);
  Tensor r = view::reshape_view(t, {2, 3, 4});
  CHECK(r.storage() == t.storage());
  CHECK(r.value_at({1, 2, 3}) == 23);
  Tensor p = view::permute(r, {2, 0, 1});  // [4, 2, 3]
  CHECK(p.shape() == Shape{4, 2, 3});
  CHECK(p.strides() == Shape{1, 12, 4});
  CHECK_FALSE(p.is_contiguous());
  CHECK(p.value_at({3, 1, 2}) == r.value_at({1, 2, 3}));
  Tensor s = view::slice(r, 2, 1, 4, 2);  // columns 1 and 3
  CHECK(s.shape() == Shape{2, 3, 2});
  CHECK(s.value_at({0, 0, 1}) == 3);
  CHECK(s.offset() == 1);
  Tensor sel = view::select(r, 1, -1);  // [2, 4], row 2 of each block
  CHECK(sel.shape() == Shape{2, 4});
  CHECK(sel.value_at({1, 0}) == 20);
  Tensor e = view::expand(view::reshape_view(arange(0, 3), {3, 1}), {2, 3, 4});
  CHECK(e.strides() == Shape{0, 1, 0});
  CHECK(e.value_at({1, 2, 3}) == 2);
  Tensor u = view::unsqueeze(r, 1);
  CHECK(u.shape() == Shape{2, 1, 3, 4});
  CHECK(view::squeeze(u, 1).shape() == r.shape());
  CHECK(view::narrow(r, 0, 1, 1).value_at({0, 0, 0}) == 12);
  CHECK_THROWS_AS(view::narrow(r, 0, 1, 2), std::out_of_range);
  CHECK_THROWS_AS(view::expand(r, {2, 5, 4}), std::invalid_argument);
  CHECK_THROWS_AS(view::permute(r, {0, 0, 1}), std::invalid_argument);
}

TEST_CASE("tensor/reshape views when strides allow, refuses otherwise") {
  Tensor t = view::reshape_view(arange(0, 24), {2, 3, 4});
  Tensor tt = view::transpose(t, 1, 2);  // [2, 4, 3]
  CHECK_FALSE(view::view_strides(tt, {8, 3}).has_value());
  CHECK(view::view_strides(tt, {2, 12}) == std::nullopt);
  // merging the (untouched) leading dim with nothing, splitting the last: allowed
  auto st = view::view_strides(tt, {2, 2, 2, 3});
  REQUIRE(st.has_value());
  CHECK(*st == Shape{12, 2, 1, 4});
  CHECK(view::reshape_view(t, {-1, 4}).shape() == Shape{6, 4});
  CHECK_THROWS_AS(view::reshape_view(t, {5, -1}), std::invalid_argument);
  CHECK_THROWS_AS(view::reshape_view(tt, {24}), std::invalid_argument);
}

TEST_CASE("tensor/contiguous copy and cast") {
  Tensor t = view::reshape_view(arange(0, 6, 1, DType::f64), {2, 3});
  Tensor c = contiguous_copy(view::transpose(t, 0, 1));
  CHECK(c.is_contiguous());
  CHECK(to_vector(c) == std::vector<double>{0, 3, 1, 4, 2, 5});
  CHECK(contiguous_copy(t).is_same(t));  // already contiguous: no copy
  Tensor i = cast(from_vector({1.7, -2.2, 3.0}, {3}), DType::i32);
  CHECK(to_vector(i) == std::vector<double>{1, -2, 3});
  Tensor b = cast(from_vector({1.0, 0.333333, 65504, -1e-8}, {4}), DType::bf16);
  CHECK(b.element_size() == 2);
  CHECK(to_vector(b)[0] == 1.0);
  Tensor h = cast(from_vector({1.0, 0.5, 65504, 1e6}, {4}), DType::f16);
  CHECK(to_vector(h) == std::vector<double>{1.0, 0.5, 65504, INFINITY});
}

TEST_CASE("tensor/half conversions round to nearest even") {
  // bf16 keeps 8 mantissa bits: 1 + 2^-8 is halfway between 1 and 1 + 2^-7 -> rounds to even (1.0).
  CHECK(bf16_to_float(float_to_bf16(1.0f + 1.0f / 256)) == 1.0f);
  CHECK(bf16_to_float(float_to_bf16(1.0f + 3.0f / 256)) == 1.0f + 4.0f / 256);
  // every f16 value survives f16 -> f32 -> f16
  for (uint32_t h = 0; h < 0x10000; ++h) {
    const float f = f16_to_float(uint16_t(h));
    if (f != f) continue;  // NaN payloads need not round trip
    REQUIRE(float_to_f16(f) == h);
  }
  CHECK(f16_to_float(0x0001) == std::ldexp(1.0f, -24));  // smallest subnormal
}

TEST_CASE("tensor/version counter is shared by views") {
  Tensor t = zeros({4});
  Tensor v = view::slice(t, 0, 1, 3);
  const uint64_t before = t.version();
  fill(v, 2.0);
  CHECK(t.version() == before + 1);
  CHECK(to_vector(t) == std::vector<double>{0, 2, 2, 0});
}

TEST_CASE("tensor/printing") {
  const std::string s = to_string(view::reshape_view(arange(0, 4), {2, 2}));
  CHECK(s.find("shape=[2, 2]") != std::string::npos);
  CHECK(s.find("[[0, 1],\n [2, 3]]") != std::string::npos);
  CHECK(to_string(arange(0, 100)).find("...") != std::string::npos);
}

TEST_CASE("tensor/broadcast shapes") {
  CHECK(view::broadcast_shapes({3, 1, 4}, {2, 1}, "t") == Shape{3, 2, 4});
  CHECK(view::broadcast_shapes({}, {2}, "t") == Shape{2});
  CHECK_THROWS_WITH_AS(view::broadcast_shapes({3}, {4}, "add"), doctest::Contains("add: shapes [3] and [4]"), std::invalid_argument);
}

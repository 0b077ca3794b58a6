// attention_qkv (self-attention straight from a packed [B, N, 3 H D] projection):
//  - the op harness: f32 forward against the composed definition in f64 (attention_composed on the
//    permuted/selected views), f64 gradcheck, strided inputs;
//  - bitwise equality, forward and gradient, with the select/permute path through attention_fused that
//    the ViT block used before (the same kernel on the same values: only the copies and the zero-filled
//    scatters are gone), with and without a key padding mask, and at 1 and 2 threads;
//  - bad shapes are refused with the op's name.
#include <omp.h>

#include <cmath>
#include <cstring>

#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "tensor/random.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

// The reference path: the packed projection viewed as [3, B, H, N, D], attention per block, heads
// concatenated back into [B, N, H D].
Tensor via_select(const Tensor& qkv, int64_t heads, const Tensor& mask, bool composed) {
  const int64_t B = qkv.size(0), N = qkv.size(1), E = qkv.size(2) / 3, D = E / heads;
  const Tensor t = permute(reshape(qkv, {B, N, 3, heads, D}), {2, 0, 3, 1, 4});
  const Tensor q = select(t, 0, 0), k = select(t, 0, 1), v = select(t, 0, 2);
  const Tensor o = composed ? attention_composed(q, k, v, mask) : attention_fused(q, k, v, mask);
  return reshape(permute(o, {0, 2, 1, 3}), {B, N, E});
}

Tensor pad_mask(int64_t B, int64_t N) {
  std::vector<double> m(size_t(B * N), 0.0);
  for (int64_t b = 0; b < B; ++b)
    for (int64_t j = 0; j < N; ++j) m[size_t(b * N + j)] = (j * 7 + b) % 5 == 0 ? 1.0 : 0.0;
  return from_vector(m, {B, N}, DType::u8);
}

// f32 tolerance: the same sums as attention_fused's harness cases (D <= 8 products per score, <= 60
// weighted values per output; see test_attention_fused.cpp): 1e-5 relative and absolute.
OpCase qkv_case(int64_t B, int64_t N, int64_t H, int64_t D, bool masked) {
  OpCase c;
  c.name = "attention_qkv B" + std::to_string(B) + " N" + std::to_string(N) + " H" + std::to_string(H) + " D" + std::to_string(D) +
           (masked ? " masked" : "");
  c.inputs = {InputSpec{{B, N, 3 * H * D}, -1.0, 1.0}};
  if (masked) c.inputs.push_back(InputSpec{{B, N}, 0, 0, false, pad_mask(B, N), 0.0});
  c.op = [H, masked](const std::vector<Tensor>& in) { return attention_qkv(in[0], H, masked ? in[1] : Tensor()); };
  c.reference = [H, masked](const std::vector<Tensor>& in) {
    NoGradGuard no_grad;
    return via_select(in[0], H, masked ? in[1] : Tensor(), true);
  };
  c.rtol = 1e-5;
  c.atol = 1e-5;
  return c;
}

std::vector<OpCase> qkv_cases() { return {qkv_case(1, 5, 1, 4, false), qkv_case(2, 7, 3, 4, false), qkv_case(2, 9, 2, 8, true)}; }

bool bitwise_equal(const Tensor& a, const Tensor& b) {
  const Tensor ac = contiguous_copy(a), bc = contiguous_copy(b);
  if (ac.shape() != bc.shape()) return false;
  const float* x = ac.data<float>();
  const float* y = bc.data<float>();
  for (int64_t i = 0; i < ac.numel(); ++i)
    if (!(x[i] == y[i])) return false;  // == so that -0 and +0 (a scatter into zeros) count as equal
  return true;
}

}  // namespace

VIGT_OP_TEST("attention_qkv", qkv_cases)

TEST_CASE("op/attention_qkv is bitwise the select/permute path, forward and gradient, at 1 and 2 threads") {
  // The ViT block's shape class (N straddles the 48-query / 96-key tiles, D 64) at a small batch.
  const int64_t B = 2, N = 100, H = 3, D = 64;
  for (bool masked : {false, true})
    for (int threads : {1, 2}) {
      CAPTURE(masked);
      CAPTURE(threads);
      omp_set_num_threads(threads);
      Generator gen(11);
      const Tensor base = uniform({B, N, 3 * H * D}, -1, 1, DType::f32, gen);
      const Tensor mask = masked ? pad_mask(B, N) : Tensor();
      const Tensor gy = uniform({B, N, H * D}, -1, 1, DType::f32, gen);
      Tensor x1 = clone(base).set_requires_grad(), x2 = clone(base).set_requires_grad();
      const Tensor y1 = attention_qkv(x1, H, mask), y2 = via_select(x2, H, mask, false);
      CHECK(y1.is_contiguous());
      CHECK(bitwise_equal(y1, y2));
      backward(y1, gy);
      backward(y2, gy);
      CHECK(bitwise_equal(x1.grad(), x2.grad()));
    }
  omp_set_num_threads(omp_get_num_procs());
}

TEST_CASE("op/attention_qkv reads strided rows in place and refuses bad shapes") {
  Generator gen(12);
  const Tensor wide = uniform({2, 6, 40}, -1, 1, DType::f32, gen);
  const Tensor qkv = narrow(wide, 2, 4, 24);  // rows of 40 floats, 24 used: H = 2, D = 4
  CHECK(bitwise_equal(attention_qkv(qkv, 2), via_select(contiguous_copy(qkv), 2, Tensor(), false)));
  CHECK_THROWS_WITH_AS(attention_qkv(zeros({2, 6, 25}), 2), doctest::Contains("attention_qkv"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(attention_qkv(zeros({6, 24}), 2), doctest::Contains("attention_qkv"), std::invalid_argument);
}

// matmul (1-D, 2-D, batched, broadcast batch, transposed views) and linear.
#include <cmath>

#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "reference.h"
#include "tensor/random.h"
#include "tensor/view.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

InputSpec spec(Shape s) { return InputSpec{std::move(s), -1.0, 1.0, true, Tensor(), 0.0}; }

// numpy matmul by definition: promote 1-D operands, broadcast the batch dims by index arithmetic,
// one dot product per output element, then drop the promoted dims.
ref::Array ref_matmul(ref::Array a, ref::Array b) {
  const bool a1 = a.dim() == 1, b1 = b.dim() == 1;
  if (a1) a.shape.insert(a.shape.begin(), 1);
  if (b1) b.shape.push_back(1);
  const int64_t m = a.shape[a.dim() - 2], k = a.shape[a.dim() - 1], n = b.shape[b.dim() - 1];
  const Shape ba(a.shape.begin(), a.shape.end() - 2), bb(b.shape.begin(), b.shape.end() - 2);
  const Shape batch = ref::broadcast_shape(ba, bb);
  Shape full = batch;
  full.push_back(m);
  full.push_back(n);
  ref::Array out(full);
  ref::Array batch_index(batch);
  const int64_t nb = shape_numel(batch);
  for (int64_t bi = 0; bi < nb; ++bi) {
    const auto bidx = batch_index.index(bi);
    auto pick = [&](const Shape& own) {  // the operand's own batch index under broadcasting
      std::vector<int64_t> i(own.size());
      for (size_t d = 0; d < own.size(); ++d) i[d] = own[d] == 1 ? 0 : bidx[bidx.size() - own.size() + d];
      return i;
    };
    auto ia = pick(ba), ib = pick(bb);
    for (int64_t i = 0; i < m; ++i)
      for (int64_t j = 0; j < n; ++j) {
        double s = 0;
        for (int64_t p = 0; p < k; ++p) {
          auto xa = ia; xa.push_back(i); xa.push_back(p);
          auto xb = ib; xb.push_back(p); xb.push_back(j);
          s += a.at(xa) * b.at(xb);
        }
        auto xo = bidx; xo.push_back(i); xo.push_back(j);
        out.at(xo) = s;
      }
  }
  Shape out_shape = batch;
  if (!a1) out_shape.push_back(m);
  if (!b1) out_shape.push_back(n);
  return ref::reshape(out, out_shape);
}

ref::Array ref_transpose_last(const ref::Array& x) {
  Shape s = x.shape;
  std::swap(s[s.size() - 1], s[s.size() - 2]);
  ref::Array out(s);
  for (int64_t f = 0; f < out.numel(); ++f) {
    auto i = out.index(f);
    std::swap(i[i.size() - 1], i[i.size() - 2]);
    out.v[f] = x.at(i);
  }
  return out;
}

// k <= 5 products of values in [-1, 1], summed in f32 (FMA or not): error <= k * 2^-24 * sum|a b| <= 5 * 6e-8 * 5
// = 1.5e-6 absolute; relative 1e-6 covers larger sums.
constexpr double kRtol = 1e-6, kAtol = 2e-6;

enum class Tr { none, a, b };

OpCase matmul_case(Shape sa, Shape sb, Tr tr = Tr::none) {
  OpCase c;
  c.name = "matmul " + shape_str(sa) + (tr == Tr::a ? "^T" : "") + " x " + shape_str(sb) + (tr == Tr::b ? "^T" : "");
  c.inputs = {spec(sa), spec(sb)};
  c.op = [tr](const std::vector<Tensor>& in) {
    // Transposed views go in as they are: the GEMM must read them through Trans flags.
    const Tensor a = tr == Tr::a ? transpose(in[0], -1, -2) : in[0];
    const Tensor b = tr == Tr::b ? transpose(in[1], -1, -2) : in[1];
    return matmul(a, b);
  };
  c.reference = [tr](const std::vector<Tensor>& in) {
    ref::Array a = ref::Array::of(in[0]), b = ref::Array::of(in[1]);
    if (tr == Tr::a) a = ref_transpose_last(a);
    if (tr == Tr::b) b = ref_transpose_last(b);
    return ref_matmul(a, b).tensor();
  };
  c.rtol = kRtol;
  c.atol = kAtol;
  return c;
}

std::vector<OpCase> matmul_cases() {
  return {
      matmul_case({5}, {5}),                   // dot -> []
      matmul_case({3, 4}, {4}),                // matrix-vector
      matmul_case({4}, {4, 3}),                // vector-matrix
      matmul_case({3, 4}, {4, 5}),
      matmul_case({2, 3, 4}, {4, 5}),          // shared b: batch folded into M
      matmul_case({2, 1, 3, 4}, {5, 4, 2}),    // broadcast batch -> [2, 5, 3, 2]
      matmul_case({3, 4}, {2, 4, 5}),          // shared a: gradient summed over the batch
      matmul_case({2, 3, 4}, {4}),             // batched matrix-vector
      matmul_case({4, 3}, {4, 5}, Tr::a),      // a^T as a view
      matmul_case({3, 4}, {5, 4}, Tr::b),      // b^T as a view (q k^T)
      matmul_case({2, 3, 4}, {2, 5, 4}, Tr::b),
      matmul_case({2, 4, 3}, {1, 4, 2}, Tr::a),
  };
}

OpCase linear_case(Shape sx, int64_t out, bool bias, bool transposed_w = false) {
  const int64_t in = sx.back();
  OpCase c;
  c.name = "linear x " + shape_str(sx) + " w [" + std::to_string(out) + "," + std::to_string(in) + "]" + (transposed_w ? " (a transposed view)" : "") + (bias ? " + b" : "");
  c.inputs = {spec(sx), spec(transposed_w ? Shape{in, out} : Shape{out, in})};
  if (bias) c.inputs.push_back(spec({out}));
  c.op = [bias, transposed_w](const std::vector<Tensor>& in) {
    const Tensor w = transposed_w ? transpose(in[1], 0, 1) : in[1];
    return linear(in[0], w, bias ? in[2] : Tensor());
  };
  c.reference = [bias, transposed_w, out, in](const std::vector<Tensor>& t) {
    const ref::Array x = ref::Array::of(t[0]), w = ref::Array::of(t[1]);
    Shape s = x.shape;
    s.back() = out;
    ref::Array y(s);
    const int64_t rows = x.numel() / in;
    for (int64_t r = 0; r < rows; ++r)
      for (int64_t o = 0; o < out; ++o) {
        double acc = bias ? to_vector(t[2])[o] : 0.0;
        for (int64_t i = 0; i < in; ++i) acc += x.v[r * in + i] * (transposed_w ? w.v[i * out + o] : w.v[o * in + i]);
        y.v[r * out + o] = acc;
      }
    return y.tensor();
  };
  // in <= 6 products plus the bias: same argument as matmul, 7 terms of <= 1.
  c.rtol = kRtol;
  c.atol = 3e-6;
  return c;
}

std::vector<OpCase> linear_cases() {
  return {
      linear_case({3, 4}, 5, true),
      linear_case({2, 3, 4}, 5, false),
      linear_case({4}, 3, true),
      linear_case({2, 3, 6}, 2, true, true),
  };
}

}  // namespace

VIGT_OP_TEST("matmul", matmul_cases)
VIGT_OP_TEST("linear", linear_cases)

TEST_CASE("op/matmul hand values") {
  Tensor a = from_vector({1, 2, 3, 4}, {2, 2}, DType::f64);
  Tensor b = from_vector({5, 6, 7, 8}, {2, 2}, DType::f64);
  CHECK(to_vector(matmul(a, b)) == std::vector<double>{19, 22, 43, 50});
  CHECK(to_vector(matmul(transpose(a, 0, 1), b)) == std::vector<double>{26, 30, 38, 44});
  CHECK(matmul(from_vector({1, 2, 3}, {3}), from_vector({4, 5, 6}, {3})).item() == 32.0);
  CHECK(matmul(zeros({2, 1, 3, 4}), zeros({5, 4, 2})).shape() == Shape{2, 5, 3, 2});
  // An empty inner dim is a sum of nothing: zeros, through both the folded and the batched path.
  for (double x : to_vector(matmul(full({2, 3, 0}, 1.0), full({0, 4}, 1.0)))) CHECK(x == 0.0);
  for (double x : to_vector(matmul(full({2, 3, 0}, 1.0), full({2, 0, 4}, 1.0)))) CHECK(x == 0.0);
  CHECK(linear(zeros({2, 0}), zeros({3, 0}), full({3}, 2.0)).shape() == Shape{2, 3});
  for (double x : to_vector(linear(zeros({2, 0}), zeros({3, 0}), full({3}, 2.0)))) CHECK(x == 2.0);
  // linear: x = [1, 2], w = [[1, 0], [0, 1], [1, 1]], b = [0.5, 0, -1] -> [1.5, 2, 2]
  Tensor y = linear(from_vector({1, 2}, {1, 2}), from_vector({1, 0, 0, 1, 1, 1}, {3, 2}), from_vector({0.5, 0, -1}, {3}));
  CHECK(to_vector(y) == std::vector<double>{1.5, 2, 2});
}

TEST_CASE("op/matmul packed QKV slices are read in place and agree with copies") {
  // [B, L, 3*D] buffer; q and k are slices of the last dim (row stride 3*D), k transposed for q k^T.
  Tensor qkv = uniform({2, 5, 12}, -1, 1, DType::f64);
  Tensor q = slice(qkv, -1, 0, 4), k = slice(qkv, -1, 4, 8);
  Tensor s = matmul(q, transpose(k, -1, -2));
  Tensor s_ref = matmul(contiguous(q), contiguous(transpose(k, -1, -2)));
  CHECK(to_vector(s) == to_vector(s_ref));
}

TEST_CASE("op/matmul rejects bad shapes") {
  CHECK_THROWS_AS(matmul(zeros({2, 3}), zeros({4, 2})), std::invalid_argument);
  CHECK_THROWS_AS(matmul(zeros({2, 2, 3}), zeros({3, 3, 2})), std::invalid_argument);  // batch 2 vs 3
  CHECK_THROWS_AS(matmul(scalar_tensor(1.0), zeros({2})), std::invalid_argument);
  CHECK_THROWS_AS(matmul(zeros({2, 2}), zeros({2, 2}, DType::f64)), std::invalid_argument);
  CHECK_THROWS_AS(linear(zeros({2, 3}), zeros({4, 2})), std::invalid_argument);
  CHECK_THROWS_AS(linear(zeros({2, 3}), zeros({4, 3}), zeros({3})), std::invalid_argument);
}

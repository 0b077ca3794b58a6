// residual_fc_stack: the harness against a plain-loop f64 reference (forward, f64 gradcheck, strided
// inputs, CUDA parity), the fused op against its composed definition forward and backward, and the
// determinism contract (the same bits at 1 and 2 threads) over many weight-gradient groups.
#include <omp.h>

#include <algorithm>
#include <cmath>

#include "autograd/ops/ops.h"
#include "kernels/cpu/cpu_features.h"
#include "op_harness.h"
#include "reference.h"
#include "tensor/random.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

struct StackCfg {
  Shape lead;  // leading dims of x0
  int64_t width, blocks, outputs;
  bool adds, head_bias, relu_head;
};

// The formulas of kernels/cpu/residual_fc_stack.h, one row at a time, in double.
ref::Array ref_stack(const StackCfg& c, const std::vector<Tensor>& in) {
  const int64_t W = c.width, K = c.blocks, O = c.outputs;
  int i = 0;
  const ref::Array x0 = ref::Array::of(in[i++]);
  const ref::Array adds = c.adds ? ref::Array::of(in[i++]) : ref::Array();
  const ref::Array w1 = ref::Array::of(in[i++]), b1 = ref::Array::of(in[i++]);
  const ref::Array w2 = ref::Array::of(in[i++]), b2 = ref::Array::of(in[i++]);
  const ref::Array wh = ref::Array::of(in[i++]);
  const ref::Array bh = c.head_bias ? ref::Array::of(in[i++]) : ref::Array();
  const int64_t rows = x0.numel() / W;
  Shape ys = c.lead;
  ys.push_back(O);
  ref::Array y(ys);
  std::vector<double> net(W), r(W), a(W);
  for (int64_t row = 0; row < rows; ++row) {
    for (int64_t w = 0; w < W; ++w) net[w] = x0.v[row * W + w];
    for (int64_t k = 0; k < K; ++k) {
      for (int64_t w = 0; w < W; ++w) r[w] = std::max(0.0, net[w] + (c.adds ? adds.v[row * K * W + k * W + w] : 0.0));
      for (int64_t o = 0; o < W; ++o) {
        double s = b1.v[k * W + o];
        for (int64_t j = 0; j < W; ++j) s += w1.v[(k * W + o) * W + j] * r[j];
        a[o] = std::max(0.0, s);
      }
      for (int64_t o = 0; o < W; ++o) {
        double s = b2.v[k * W + o];
        for (int64_t j = 0; j < W; ++j) s += w2.v[(k * W + o) * W + j] * a[j];
        net[o] = r[o] + s;
      }
    }
    for (int64_t q = 0; q < O; ++q) {
      double s = c.head_bias ? bh.v[q] : 0.0;
      for (int64_t w = 0; w < W; ++w) s += wh.v[q * W + w] * (c.relu_head ? std::max(0.0, net[w]) : net[w]);
      y.v[row * O + q] = s;
    }
  }
  return y;
}

InputSpec spec(Shape s, double lo, double hi) { return InputSpec{std::move(s), lo, hi, true, Tensor(), 0.0}; }

std::vector<InputSpec> stack_inputs(const StackCfg& c) {
  const int64_t W = c.width, KW = c.blocks * W;
  Shape xs = c.lead, as = c.lead;
  xs.push_back(W);
  as.push_back(KW);
  // Weights in +-0.25 (std 0.14): a W-term product keeps its input's scale (0.14 sqrt(W) ~ 0.8 at W = 32),
  // so the activations stay O(1) through the blocks and the f32 tolerance below is about them.
  std::vector<InputSpec> s = {spec(xs, -1, 1)};
  if (c.adds) s.push_back(spec(as, -1, 1));
  for (const Shape& ws : {Shape{KW, W}, Shape{KW}, Shape{KW, W}, Shape{KW}}) s.push_back(spec(ws, -0.25, 0.25));
  s.push_back(spec({c.outputs, W}, -0.5, 0.5));
  if (c.head_bias) s.push_back(spec({c.outputs}, -0.5, 0.5));
  return s;
}

Tensor run_stack(const StackCfg& c, const std::vector<Tensor>& in) {
  int i = 0;
  const Tensor x0 = in[i++];
  const Tensor adds = c.adds ? in[i++] : Tensor();
  const Tensor w1 = in[i++], b1 = in[i++], w2 = in[i++], b2 = in[i++], wh = in[i++];
  const Tensor bh = c.head_bias ? in[i++] : Tensor();
  return residual_fc_stack(x0, adds, w1, b1, w2, b2, wh, bh, c.relu_head);
}

std::vector<OpCase> stack_cases() {
  const std::vector<StackCfg> cfgs = {
      {{2, 37}, 16, 5, 1, true, true, true},    // the occupancy predictor's form; 74 rows: one full block and a tail
      {{70}, 32, 1, 2, false, false, false},    // the offset predictor's: one block, 2-wide head, no bias, no ReLU
      {{3, 5}, 5, 2, 3, true, true, true},      // a width the AVX-512 product does not take (portable path)
      {{1, 300}, 16, 2, 1, true, true, false},  // 300 rows: two weight-gradient groups
  };
  std::vector<OpCase> out;
  for (const auto& cfg : cfgs) {
    OpCase c;
    Shape xs = cfg.lead;
    xs.push_back(cfg.width);
    c.name = "residual_fc_stack x0 " + shape_str(xs) + " K " + std::to_string(cfg.blocks) + " O " + std::to_string(cfg.outputs) +
             (cfg.adds ? " adds" : "") + (cfg.head_bias ? " head_b" : "") + (cfg.relu_head ? " relu_head" : "");
    c.inputs = stack_inputs(cfg);
    c.op = [cfg](const std::vector<Tensor>& in) { return run_stack(cfg, in); };
    c.reference = [cfg](const std::vector<Tensor>& in) { return ref_stack(cfg, in).tensor(); };
    // f32: 2K + 1 chained products of at most W = 32 terms of O(1) values; each adds <= W u (u = 6e-8)
    // of its operands' scale to the running values, 11 of them ~2e-5 worst case, rounding errors of
    // random sign make it ~1e-6 typical. The ReLU kinks are not an issue: a value within 2e-5 of 0
    // changes the output by at most that much times a weight.
    c.rtol = 2e-5;
    c.atol = 2e-5;
    out.push_back(c);
  }
  return out;
}

// The composed definition (autograd/ops/residual_fc_stack.h), op by op.
Tensor composed_stack(const Tensor& x0, const Tensor& adds, const Tensor& w1, const Tensor& b1, const Tensor& w2, const Tensor& b2,
                      const Tensor& wh, const Tensor& bh, bool relu_head) {
  const int64_t W = w1.size(1), K = w1.size(0) / W;
  Tensor net = x0;
  for (int64_t k = 0; k < K; ++k) {
    Tensor x = adds.defined() ? net + narrow(adds, -1, k * W, W) : net;
    Tensor r = relu(x);
    Tensor a = relu(linear(r, narrow(w1, 0, k * W, W), narrow(b1, 0, k * W, W)));
    net = r + linear(a, narrow(w2, 0, k * W, W), narrow(b2, 0, k * W, W));
  }
  return linear(relu_head ? relu(net) : net, wh, bh);
}

struct Leaves {
  Tensor x0, adds, w1, b1, w2, b2, wh, bh;
  std::vector<Tensor*> all() { return {&x0, &adds, &w1, &b1, &w2, &b2, &wh, &bh}; }
};

Leaves random_leaves(int64_t rows, int64_t W, int64_t K, int64_t O, DType dtype, uint64_t seed) {
  Generator gen(seed);
  Leaves l;
  l.x0 = uniform({rows, W}, -1, 1, dtype, gen);
  l.adds = uniform({rows, K * W}, -1, 1, dtype, gen);
  l.w1 = uniform({K * W, W}, -0.25, 0.25, dtype, gen);
  l.b1 = uniform({K * W}, -0.25, 0.25, dtype, gen);
  l.w2 = uniform({K * W, W}, -0.25, 0.25, dtype, gen);
  l.b2 = uniform({K * W}, -0.25, 0.25, dtype, gen);
  l.wh = uniform({O, W}, -0.5, 0.5, dtype, gen);
  l.bh = uniform({O}, -0.5, 0.5, dtype, gen);
  for (Tensor* t : l.all()) t->set_requires_grad(true);
  return l;
}

// y and every gradient of L = sum(y * wy) for a fixed random wy.
std::vector<Tensor> outputs_and_grads(Leaves& l, bool fused, bool relu_head, uint64_t seed) {
  for (Tensor* t : l.all()) t->set_grad(Tensor());
  Tensor y = fused ? residual_fc_stack(l.x0, l.adds, l.w1, l.b1, l.w2, l.b2, l.wh, l.bh, relu_head)
                   : composed_stack(l.x0, l.adds, l.w1, l.b1, l.w2, l.b2, l.wh, l.bh, relu_head);
  Generator gen(seed);
  const Tensor wy = uniform(y.shape(), -1, 1, y.dtype(), gen);
  autograd::backward(sum(y * wy));
  std::vector<Tensor> out = {y.detach()};
  for (Tensor* t : l.all()) out.push_back(t->grad());
  return out;
}

const char* kGradNames[] = {"y", "x0", "adds", "w1", "b1", "w2", "b2", "head_w", "head_b"};

}  // namespace

VIGT_OP_TEST("residual_fc_stack", stack_cases)

TEST_CASE("op/residual_fc_stack equals its composed definition, forward and backward, in f32") {
  // The decoder's shape (W 32, K 5, O 1) on 1000 rows: several row blocks and 4 weight-gradient groups.
  // The weight gradients sum 1000 rows of O(1) products: both sides accumulate in f32 in different
  // orders, ~sqrt(1000) u relative to the sum of |terms| each; 1e-4 of the gradient's scale bounds it.
  for (const bool relu_head : {true, false}) {
    CAPTURE(relu_head);
    Leaves l = random_leaves(1000, 32, 5, 1, DType::f32, 11);
    const auto fused = outputs_and_grads(l, true, relu_head, 12);
    const auto composed = outputs_and_grads(l, false, relu_head, 12);
    for (size_t i = 0; i < fused.size(); ++i) {
      CAPTURE(kGradNames[i]);
      const double scale = max(abs(composed[i])).item();
      test::check_close(fused[i], composed[i], 1e-4, 1e-4 * scale, kGradNames[i]);
    }
  }
}

TEST_CASE("op/residual_fc_stack gives the same bits at 1 and 2 threads and on every ISA within rounding") {
  const int before = omp_get_max_threads();
  Leaves l = random_leaves(5000, 32, 5, 1, DType::f32, 21);  // 79 row blocks, 20 weight-gradient groups
  omp_set_num_threads(1);
  const auto one = outputs_and_grads(l, true, true, 22);
  omp_set_num_threads(2);
  const auto two = outputs_and_grads(l, true, true, 22);
  omp_set_num_threads(before);
  for (size_t i = 0; i < one.size(); ++i) {
    CAPTURE(kGradNames[i]);
    CHECK(max(abs(one[i] - two[i])).item() == 0.0);
  }
  // The portable product against the AVX-512 one (where this CPU has it): the same sums in the same
  // order, apart from FMA contraction, so within the f32 tolerance of the composed comparison.
  cpu::IsaGuard guard(cpu::Isa::scalar);
  const auto scalar = outputs_and_grads(l, true, true, 22);
  for (size_t i = 0; i < one.size(); ++i) {
    CAPTURE(kGradNames[i]);
    const double scale = max(abs(one[i])).item();
    test::check_close(scalar[i], one[i], 1e-4, 1e-4 * scale, kGradNames[i]);
  }
}

TEST_CASE("op/residual_fc_stack names the bad operand") {
  Generator gen(3);
  const Tensor x0 = uniform({4, 8}, -1, 1, DType::f32, gen);
  const Tensor w = uniform({16, 8}, -1, 1, DType::f32, gen), b = uniform({16}, -1, 1, DType::f32, gen), wh = uniform({1, 8}, -1, 1, DType::f32, gen);
  CHECK_NOTHROW(residual_fc_stack(x0, Tensor(), w, b, w, b, wh, Tensor(), true));
  CHECK_THROWS_WITH_AS(residual_fc_stack(x0, uniform({4, 8}, -1, 1, DType::f32, gen), w, b, w, b, wh, Tensor(), true),
                       doctest::Contains("adds has shape [4, 8], expected [4, 16]"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(residual_fc_stack(x0, Tensor(), uniform({8, 8}, -1, 1, DType::f32, gen), b, w, b, wh, Tensor(), true),
                       doctest::Contains("b1 has shape [16], expected [8]"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(residual_fc_stack(uniform({4, 7}, -1, 1, DType::f32, gen), Tensor(), w, b, w, b, wh, Tensor(), true),
                       doctest::Contains("x0 [4, 7] must end in the width 8"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(residual_fc_stack(x0, Tensor(), w, b, w, b, Tensor(), Tensor(), true), doctest::Contains("head_w"),
                       std::invalid_argument);
}

// conv2d and conv_transpose2d: the configurations the model uses (patch embed 14x14/14, 1x1,
// 3x3 pad 1, 3x3 stride 2 pad 1; transposed k = s = 2 and 4) plus general and overlapping ones.
#include <omp.h>

#include <stdexcept>

#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "reference.h"
#include "tensor/random.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

struct ConvCfg {
  std::string label;
  Shape x, w;
  bool bias;
  std::array<int64_t, 2> stride, padding, output_padding;
};

// Naive direct convolution: out[n,o,y,x] = b[o] + sum_{c,i,j} x[n,c,y*sh-ph+i, x*sw-pw+j] w[o,c,i,j].
ref::Array ref_conv2d(const ref::Array& x, const ref::Array& w, const ref::Array* b, const ConvCfg& c) {
  const int64_t N = x.shape[0], C = x.shape[1], H = x.shape[2], W = x.shape[3], O = w.shape[0], KH = w.shape[2], KW = w.shape[3];
  const int64_t HO = (H + 2 * c.padding[0] - KH) / c.stride[0] + 1, WO = (W + 2 * c.padding[1] - KW) / c.stride[1] + 1;
  ref::Array out({N, O, HO, WO});
  for (int64_t n = 0; n < N; ++n)
    for (int64_t o = 0; o < O; ++o)
      for (int64_t y = 0; y < HO; ++y)
        for (int64_t xo = 0; xo < WO; ++xo) {
          double s = b ? b->v[o] : 0.0;
          for (int64_t ci = 0; ci < C; ++ci)
            for (int64_t i = 0; i < KH; ++i)
              for (int64_t j = 0; j < KW; ++j) {
                const int64_t iy = y * c.stride[0] - c.padding[0] + i, ix = xo * c.stride[1] - c.padding[1] + j;
                if (iy >= 0 && iy < H && ix >= 0 && ix < W) s += x.at({n, ci, iy, ix}) * w.at({o, ci, i, j});
              }
          out.at({n, o, y, xo}) = s;
        }
  return out;
}

// Naive scatter form of the transposed convolution: every input pixel stamps w[c, :, :, :] onto
// the output at (iy*sh - ph, ix*sw - pw); bias added once per output pixel.
ref::Array ref_conv_transpose2d(const ref::Array& x, const ref::Array& w, const ref::Array* b, const ConvCfg& c) {
  const int64_t N = x.shape[0], C = x.shape[1], H = x.shape[2], W = x.shape[3], O = w.shape[1], KH = w.shape[2], KW = w.shape[3];
  const int64_t HO = (H - 1) * c.stride[0] - 2 * c.padding[0] + KH + c.output_padding[0];
  const int64_t WO = (W - 1) * c.stride[1] - 2 * c.padding[1] + KW + c.output_padding[1];
  ref::Array out({N, O, HO, WO});
  for (int64_t n = 0; n < N; ++n)
    for (int64_t o = 0; o < O; ++o)
      for (int64_t y = 0; y < HO; ++y)
        for (int64_t xo = 0; xo < WO; ++xo) out.at({n, o, y, xo}) = b ? b->v[o] : 0.0;
  for (int64_t n = 0; n < N; ++n)
    for (int64_t ci = 0; ci < C; ++ci)
      for (int64_t iy = 0; iy < H; ++iy)
        for (int64_t ix = 0; ix < W; ++ix)
          for (int64_t o = 0; o < O; ++o)
            for (int64_t i = 0; i < KH; ++i)
              for (int64_t j = 0; j < KW; ++j) {
                const int64_t y = iy * c.stride[0] - c.padding[0] + i, xo = ix * c.stride[1] - c.padding[1] + j;
                if (y >= 0 && y < HO && xo >= 0 && xo < WO) out.at({n, o, y, xo}) += x.at({n, ci, iy, ix}) * w.at({ci, o, i, j});
              }
  return out;
}

// f32 forward tolerance: each output sums K = C*kh*kw products of values in [-1, 1]. The GEMM's f32
// accumulation errs by at most ~K u per partial sum in the worst case, statistically ~u sqrt(K)
// times the partial sums' size (<= sqrt(K) for random signs); atol = 4u K = 2.4e-7 K covers the
// statistical error with a wide margin at every K used here (27 .. 588) and stays far below the
// O(1) error of any indexing bug.
OpCase make_case(const std::string& op, const ConvCfg& cfg, bool transposed) {
  OpCase c;
  c.name = op + " " + cfg.label + " x" + shape_str(cfg.x) + " w" + shape_str(cfg.w) + (cfg.bias ? " +bias" : "");
  c.inputs = {InputSpec{cfg.x}, InputSpec{cfg.w}};
  if (cfg.bias) c.inputs.push_back(InputSpec{{transposed ? cfg.w[1] : cfg.w[0]}});
  c.op = [cfg, transposed](const std::vector<Tensor>& in) {
    const Tensor b = cfg.bias ? in[2] : Tensor();
    return transposed ? conv_transpose2d(in[0], in[1], b, cfg.stride, cfg.padding, cfg.output_padding)
                      : conv2d(in[0], in[1], b, cfg.stride, cfg.padding);
  };
  c.reference = [cfg, transposed](const std::vector<Tensor>& in) {
    const ref::Array x = ref::Array::of(in[0]), w = ref::Array::of(in[1]);
    ref::Array b;
    if (cfg.bias) b = ref::Array::of(in[2]);
    return (transposed ? ref_conv_transpose2d(x, w, cfg.bias ? &b : nullptr, cfg) : ref_conv2d(x, w, cfg.bias ? &b : nullptr, cfg)).tensor();
  };
  const int64_t k = transposed ? cfg.x[1] * cfg.w[2] * cfg.w[3] : cfg.w[1] * cfg.w[2] * cfg.w[3];
  c.rtol = 1e-5;
  c.atol = 2.4e-7 * double(k);
  return c;
}

std::vector<OpCase> conv2d_cases() {
  const std::vector<ConvCfg> cfgs = {
      {"patch-embed 14x14 s14", {1, 3, 28, 42}, {2, 3, 14, 14}, true, {14, 14}, {0, 0}, {0, 0}},
      {"1x1", {2, 5, 3, 4}, {3, 5, 1, 1}, true, {1, 1}, {0, 0}, {0, 0}},
      {"3x3 p1", {2, 3, 5, 6}, {4, 3, 3, 3}, true, {1, 1}, {1, 1}, {0, 0}},
      {"3x3 s2 p1", {1, 3, 7, 6}, {2, 3, 3, 3}, false, {2, 2}, {1, 1}, {0, 0}},
      {"2x3 s(2,1) p(0,1)", {2, 2, 5, 5}, {3, 2, 2, 3}, false, {2, 1}, {0, 1}, {0, 0}},
      {"1x1 s2", {1, 3, 5, 4}, {2, 3, 1, 1}, true, {2, 2}, {0, 0}, {0, 0}},
  };
  std::vector<OpCase> cases;
  for (const auto& cfg : cfgs) cases.push_back(make_case("conv2d", cfg, false));
  return cases;
}

std::vector<OpCase> conv_transpose2d_cases() {
  const std::vector<ConvCfg> cfgs = {
      {"k2 s2", {2, 3, 3, 4}, {3, 2, 2, 2}, true, {2, 2}, {0, 0}, {0, 0}},
      {"k4 s4", {1, 2, 2, 3}, {2, 3, 4, 4}, true, {4, 4}, {0, 0}, {0, 0}},
      {"k3 s2 p1 op1 (overlapping)", {1, 2, 3, 3}, {2, 3, 3, 3}, true, {2, 2}, {1, 1}, {1, 1}},
      {"1x1", {2, 3, 2, 3}, {3, 4, 1, 1}, false, {1, 1}, {0, 0}, {0, 0}},
      {"k3x2 s(1,2) p(1,0) op(0,1)", {1, 2, 4, 3}, {2, 2, 3, 2}, false, {1, 2}, {1, 0}, {0, 1}},
  };
  std::vector<OpCase> cases;
  for (const auto& cfg : cfgs) cases.push_back(make_case("conv_transpose2d", cfg, true));
  return cases;
}

}  // namespace

VIGT_OP_TEST("conv2d", conv2d_cases)
VIGT_OP_TEST("conv_transpose2d", conv_transpose2d_cases)

TEST_CASE("op/conv2d rejects bad shapes with a message naming the op") {
  const Tensor x = zeros({1, 3, 5, 5}), w = zeros({2, 3, 3, 3});
  CHECK_THROWS_WITH_AS(conv2d(zeros({3, 5, 5}), w), doctest::Contains("conv2d"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(conv2d(x, zeros({2, 4, 3, 3})), doctest::Contains("channels"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(conv2d(x, w, zeros({3})), doctest::Contains("bias"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(conv2d(x, zeros({2, 3, 7, 7})), doctest::Contains("does not fit"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(conv2d(x, w, Tensor(), {0, 1}), doctest::Contains("stride"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(conv_transpose2d(x, zeros({3, 2, 3, 3}), Tensor(), {2, 2}, {1, 1}, {2, 0}), doctest::Contains("output_padding"),
                       std::invalid_argument);
  CHECK_THROWS_WITH_AS(conv_transpose2d(x, zeros({2, 3, 3, 3})), doctest::Contains("channels"), std::invalid_argument);
}

TEST_CASE("op/conv_transpose2d k = s places each input pixel's kernel in its own block") {
  // out[:, s*y+a, s*x+b] = bias + sum_c x[c, y, x] W[c, :, a, b] (vigt-reference.md 2.5): with one input
  // channel of value v at (y, x) = (1, 0) and W[0, 0] = [[1, 2], [3, 4]], block (1, 0) is v * W + bias
  // and every other block is the bias alone.
  Tensor x = zeros({1, 1, 2, 2}, DType::f64);
  x.data<double>()[2] = 3.0;  // (y, x) = (1, 0)
  const Tensor w = from_vector({1, 2, 3, 4}, {1, 1, 2, 2}, DType::f64);
  const Tensor b = from_vector({0.5}, {1}, DType::f64);
  const auto out = to_vector(conv_transpose2d(x, w, b, {2, 2}));
  const std::vector<double> expected = {0.5, 0.5, 0.5, 0.5,  //
                                        0.5, 0.5, 0.5, 0.5,  //
                                        3.5, 6.5, 0.5, 0.5,  //
                                        9.5, 12.5, 0.5, 0.5};
  CHECK(out == expected);
}

TEST_CASE("op/conv2d and conv_transpose2d are the same at any thread count") {
  // im2col/col2im split rows/channels between threads and the GEMM splits M and N only, so every
  // output and gradient element is summed in one fixed order: bitwise equal for 1 and 3 threads.
  // Sizes above the im2col/col2im parallel threshold (2^15 column elements).
  Tensor x = uniform({2, 16, 40, 40}, -1, 1, DType::f32).set_requires_grad();
  Tensor w = uniform({32, 16, 3, 3}, -1, 1, DType::f32).set_requires_grad();
  Tensor b = uniform({32}, -1, 1, DType::f32).set_requires_grad();
  Tensor wt = uniform({32, 16, 4, 4}, -1, 1, DType::f32).set_requires_grad();  // transposed: 32 -> 16
  auto run = [&](int threads) {
    const int before = omp_get_max_threads();
    omp_set_num_threads(threads);
    for (const Tensor* t : {&x, &w, &b, &wt}) t->set_grad(Tensor());
    Tensor y = conv2d(x, w, b, {2, 2}, {1, 1});                   // [2, 32, 20, 20]
    Tensor z = conv_transpose2d(y, wt, Tensor(), {2, 2}, {1, 1});  // [2, 16, 40, 40], overlapping
    Generator gen(7);
    backward(z, uniform(z.shape(), -1, 1, DType::f32, gen));
    omp_set_num_threads(before);
    return std::vector<std::vector<double>>{to_vector(z), to_vector(x.grad()), to_vector(w.grad()), to_vector(b.grad()), to_vector(wt.grad())};
  };
  CHECK(run(1) == run(3));
}

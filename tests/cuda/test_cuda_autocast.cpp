// BF16 autocast (autograd/autocast.h): linear, conv2d and conv_transpose2d of f32 CUDA tensors under
// the guard compute exactly "BF16-rounded operands, f32 accumulation, f32 result", forward and
// backward. The reference is that definition itself, in float64 on the CPU: the operands rounded to
// BF16 first (x, w, and the incoming gradient for the dX / dW products), everything after in f64.
//
// Tolerances. The GPU differs from that reference only by its f32 accumulation and the f32 store:
// ~6e-8 * sqrt(K) relative for the longest sums here (K = 3 * 3 * 48 = 432 for the conv products,
// the weight gradients' K = N * H * W = 2 * 24 * 20 = 960): ~2e-6; 2e-5 leaves 10x. The same ops
// without the rounding (exact f32) sit ~2^-9 / sqrt(3) ~ 1e-3 away from the rounded reference, so
// the test also tells the two paths apart (it checks both distances).
#include <doctest/doctest.h>

#include <cmath>
#include <string>

#include "autograd/ops/ops.h"
#include "cuda/have_gpu.h"
#include "kernels/cuda/reduce.h"
#include "cuda/rel_l2.h"
#include "tensor/random.h"
#include "tensor/view.h"

using namespace vigt;

namespace {

using test::rel_l2;

Tensor to_f64(const Tensor& t) { return cast(to_device(t, Device::cpu), DType::f64); }
Tensor bf16_rounded_f64(const Tensor& t) { return cast(cast(to_device(t, Device::cpu), DType::bf16), DType::f64); }

constexpr double kTol = 2e-5;       // f32 accumulation against the f64 definition (see the top)
constexpr double kRounding = 1e-4;  // the least distance at which BF16 rounding shows

// An op with parameters x, w, b, run three ways: on the GPU under autocast; in f64 on the CPU from
// BF16-rounded x and w (and the rounded upstream gradient r for dX / dW); and, to show that the
// rounding happened, on the GPU in exact f32. `op(x, w, b)` is the op.
template <typename Op>
void check_autocast(const std::string& name, Op op, const Shape& xs, const Shape& ws, int64_t out_channels) {
  CAPTURE(name);
  Generator gen(7);
  const Tensor x = uniform(xs, -1, 1, DType::f32, gen), w = uniform(ws, -0.5, 0.5, DType::f32, gen), b = uniform({out_channels}, -1, 1, DType::f32, gen);
  // The GPU under autocast.
  const Tensor xg = to_device(x, Device::cuda), wg = to_device(w, Device::cuda), bg = to_device(b, Device::cuda);
  xg.set_requires_grad(), wg.set_requires_grad(), bg.set_requires_grad();
  Tensor y;
  {
    AutocastBf16 autocast;
    y = op(xg, wg, bg);
  }
  REQUIRE(y.dtype() == DType::f32);
  const Tensor r = uniform(y.shape(), -1, 1, DType::f32, gen);  // the upstream gradient dL/dy
  backward(y, to_device(r, Device::cuda));
  REQUIRE(xg.grad().dtype() == DType::f32);
  REQUIRE(wg.grad().dtype() == DType::f32);
  // The definition: forward and dX / dW from rounded operands, d(bias) from r itself.
  const Tensor xr = bf16_rounded_f64(x), wr = bf16_rounded_f64(w), b64 = to_f64(b);
  xr.set_requires_grad(), wr.set_requires_grad(), b64.set_requires_grad();
  const Tensor y_ref = op(xr, wr, b64);
  backward(y_ref, bf16_rounded_f64(r));
  const Tensor gb_ref = sum(to_f64(r), y.dim() == 4 ? std::vector<int64_t>{0, 2, 3} : std::vector<int64_t>{0, 1});
  const double ey = rel_l2(y, y_ref), egx = rel_l2(xg.grad(), xr.grad()), egw = rel_l2(wg.grad(), wr.grad()), egb = rel_l2(bg.grad(), gb_ref);
  MESSAGE(name << ": rel. L2 to the BF16 definition: y " << ey << ", dx " << egx << ", dw " << egw << ", db " << egb);
  CHECK(ey <= kTol);
  CHECK(egx <= kTol);
  CHECK(egw <= kTol);
  CHECK(egb <= kTol);
  // Exact f32 on the same GPU is far from the rounded definition: autocast did round.
  const Tensor y_exact = op(xg, wg, bg);
  CHECK(rel_l2(y_exact, y_ref) >= kRounding);
  CHECK(rel_l2(y_exact, y_ref) <= 1e-2);  // and BF16's rounding is all that separates them
}

}  // namespace

TEST_CASE("cuda/autocast: linear under BF16 autocast is f32 accumulation of BF16-rounded operands, forward and backward") {
  if (!test::have_gpu()) return;
  // 3-D x (rows merged into M), in = 96 (wgmma-aligned) and in = 36 (a fallback kernel's shape).
  check_autocast("linear 96", [](const Tensor& x, const Tensor& w, const Tensor& b) { return linear(x, w, b); }, {2, 37, 96}, {80, 96}, 80);
  check_autocast("linear 36", [](const Tensor& x, const Tensor& w, const Tensor& b) { return linear(x, w, b); }, {2, 37, 36}, {20, 36}, 20);
  // 1200 rows: the backward's cast and bias gradient in one pass (kernels/cuda/reduce.h).
  check_autocast("linear 96, 1200 rows", [](const Tensor& x, const Tensor& w, const Tensor& b) { return linear(x, w, b); }, {4, 300, 96}, {80, 96}, 80);
}

TEST_CASE("cuda/autocast: the fused bf16 cast + column sums give the separate cast's and sum's bits") {
  if (!test::have_gpu()) return;
  Generator gen(9);
  // Chunks of 1024 rows: one ragged chunk, many chunks, the decoder's 32 columns, the ViT's 4096; and
  // shapes the column-strip path does not take (too few rows, too many columns, one column).
  for (const Shape& shape : {Shape{300, 32}, Shape{150001, 32}, Shape{1878, 4096}, Shape{2048, 70}}) {
    CAPTURE(shape_str(shape));
    const Tensor g = to_device(normal(shape, 0, 2, DType::f32, gen), Device::cuda);
    Tensor gb = empty(shape, DType::bf16, Device::cuda), sums = empty({shape[1]}, DType::f32, Device::cuda);
    REQUIRE(cuda::cast_bf16_with_column_sums(g, gb, sums));
    CHECK(to_vector(gb) == to_vector(cast(g, DType::bf16)));
    CHECK(to_vector(sums) == to_vector(sum(g, {0})));
  }
  for (const Shape& shape : {Shape{255, 32}, Shape{300, 65536}, Shape{5000, 1}}) {
    CAPTURE(shape_str(shape));
    const Tensor g = zeros(shape, DType::f32, Device::cuda);
    CHECK_FALSE(cuda::cast_bf16_with_column_sums(g, empty(shape, DType::bf16, Device::cuda), empty({shape[1]}, DType::f32, Device::cuda)));
  }
  const Tensor g = zeros({300, 8}, DType::f32, Device::cuda);
  CHECK_THROWS_WITH_AS(cuda::cast_bf16_with_column_sums(g, empty({300, 8}, DType::f32, Device::cuda), empty({8}, DType::f32, Device::cuda)),
                       doctest::Contains("expected contiguous f32 [M, N], bf16 [M, N] and f32 [N]"), std::invalid_argument);
}

TEST_CASE("cuda/autocast: conv2d and conv_transpose2d under BF16 autocast match the BF16 definition") {
  if (!test::have_gpu()) return;
  // C % 8 == 0 takes the channels-last columns (kernels/cuda/conv.cu), C = 3 the f32-NCHW im2col.
  check_autocast("conv2d 3x3", [](const Tensor& x, const Tensor& w, const Tensor& b) { return conv2d(x, w, b, {1, 1}, {1, 1}); }, {2, 48, 24, 20},
                 {32, 48, 3, 3}, 32);
  check_autocast("conv2d 3x3 stride 2", [](const Tensor& x, const Tensor& w, const Tensor& b) { return conv2d(x, w, b, {2, 2}, {1, 1}); },
                 {2, 16, 25, 19}, {24, 16, 3, 3}, 24);
  check_autocast("conv2d 5x3 pad (2, 0)", [](const Tensor& x, const Tensor& w, const Tensor& b) { return conv2d(x, w, b, {1, 1}, {2, 0}); },
                 {3, 8, 9, 11}, {16, 8, 5, 3}, 16);
  check_autocast("conv2d 3x3, 3 channels", [](const Tensor& x, const Tensor& w, const Tensor& b) { return conv2d(x, w, b, {1, 1}, {1, 1}); },
                 {2, 3, 14, 15}, {16, 3, 3, 3}, 16);
  check_autocast("conv2d 1x1", [](const Tensor& x, const Tensor& w, const Tensor& b) { return conv2d(x, w, b); }, {2, 40, 12, 10}, {64, 40, 1, 1}, 64);
  check_autocast("conv_transpose2d k = s = 2",
                 [](const Tensor& x, const Tensor& w, const Tensor& b) { return conv_transpose2d(x, w, b, {2, 2}, {0, 0}); }, {2, 48, 12, 10},
                 {48, 32, 2, 2}, 32);
}

TEST_CASE("cuda/autocast: the guard leaves CPU and f64 tensors alone, and ends with its scope") {
  Generator gen(3);
  const Tensor x = uniform({5, 24}, -1, 1, DType::f32, gen), w = uniform({8, 24}, -1, 1, DType::f32, gen);
  const Tensor plain = linear(x, w);
  CHECK(!autograd::autocast_bf16());
  Tensor cast_on;
  {
    AutocastBf16 autocast;
    CHECK(autograd::autocast_bf16());
    {
      AutocastBf16 off(false);  // nested: a region back in full precision
      CHECK(!autograd::autocast_bf16());
    }
    CHECK(autograd::autocast_bf16());
    cast_on = linear(x, w);
  }
  CHECK(!autograd::autocast_bf16());
  CHECK(to_vector(cast_on) == to_vector(plain));  // bitwise: CPU ops ignore autocast
  if (!test::have_gpu()) return;
  const Tensor xd = to_device(cast(x, DType::f64), Device::cuda), wd = to_device(cast(w, DType::f64), Device::cuda);
  const Tensor exact = linear(xd, wd);
  AutocastBf16 autocast;
  CHECK(to_vector(linear(xd, wd)) == to_vector(exact));  // f64 on the GPU: untouched too
}

TEST_CASE("cuda/autocast: f32 <-> bf16 casts on the GPU give the CPU's bits (the vectorized path and the general one)") {
  if (!test::have_gpu()) return;
  Generator gen(5);
  Tensor x = uniform({4099}, -3e4, 3e4, DType::f32, gen);  // n % 4 == 3: the vectorized kernel's tail
  std::vector<double> v = to_vector(x);
  v[0] = std::nan(""), v[1] = INFINITY, v[2] = -INFINITY, v[3] = 3.4e38, v[4] = 1e-40, v[5] = -0.0;  // specials, a bf16 overflow, a subnormal
  x = from_vector(v, {4099});
  const Tensor xd = to_device(x, Device::cuda);
  // Contiguous and aligned (vectorized), then a view at an odd offset (misaligned: the general path).
  for (const int64_t offset : {int64_t(0), int64_t(1)}) {
    CAPTURE(offset);
    const Tensor src = view::narrow(xd, 0, offset, 4099 - offset), host = view::narrow(x, 0, offset, 4099 - offset);
    const Tensor down = cast(src, DType::bf16), want_down = cast(host, DType::bf16);
    const std::vector<double> got = to_vector(down), want = to_vector(want_down);
    REQUIRE(got.size() == want.size());
    for (size_t i = 0; i < got.size(); ++i) {
      CAPTURE(i);
      if (std::isnan(want[i])) CHECK(std::isnan(got[i]));
      else CHECK(got[i] == want[i]);
    }
    const std::vector<double> up = to_vector(cast(down, DType::f32)), want_up = to_vector(cast(want_down, DType::f32));
    for (size_t i = 0; i < up.size(); ++i)
      if (!std::isnan(want_up[i])) CHECK(up[i] == want_up[i]);
  }
}

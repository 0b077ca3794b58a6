// Device tensors through the tensor layer and autograd: strided copies, casts, fills and
// contiguous() on the GPU agree with the CPU bit for bit; gradients accumulate on the device; the
// fused multi-tensor AdamW matches the CPU update exactly; sum_of_squares is deterministic.
// Without a GPU every case says it skipped.
#include <doctest/doctest.h>

#include <cmath>

#include "autograd/ops/ops.h"
#include "kernels/cpu/adamw.h"
#include "kernels/cpu/reduce.h"
#include "kernels/cuda/adamw.h"
#include "kernels/cuda/reduce.h"
#include "kernels/cuda/runtime.h"
#include "cuda/have_gpu.h"
#include "tensor/random.h"
#include "tensor/view.h"

using namespace vigt;
using vigt::test::have_gpu;

namespace {

Tensor on_gpu(const Tensor& t) { return to_device(t, Device::cuda); }

}  // namespace

TEST_CASE("cuda/strided copies, casts and fills match the CPU bit for bit") {
  if (!have_gpu()) return;
  Generator gen(7);
  const Tensor host = normal({6, 5, 4}, 0, 3, DType::f32, gen);
  const Tensor dev = on_gpu(host);
  // A transposed, sliced, expanded view, made contiguous on each device.
  auto views = [](const Tensor& t) {
    return std::vector<Tensor>{view::permute(t, {2, 0, 1}), view::slice(t, 1, 1, 5, 2), view::expand(view::slice(t, 0, 2, 3), {3, 5, 4}),
                               view::select(t, 2, 3)};
  };
  const auto hv = views(host), dv = views(dev);
  for (size_t i = 0; i < hv.size(); ++i) {
    CAPTURE(i);
    const Tensor hc = contiguous_copy(hv[i]), dc = contiguous_copy(dv[i]);
    CHECK(dc.device() == Device::cuda);
    CHECK(dc.is_contiguous());
    CHECK(to_vector(dc) == to_vector(hc));
    // Device -> host of a strided view, and host -> device into a strided destination.
    CHECK(to_vector(to_device(dv[i], Device::cpu)) == to_vector(hv[i]));
    // (u8 left out: converting a negative float to u8 is undefined behaviour in C++, and the CPU
    // and GPU resolve it differently.)
    for (DType t : {DType::f64, DType::i32, DType::i64, DType::bf16, DType::f16}) {
      CAPTURE(dtype_name(t));
      CHECK(to_vector(cast(dv[i], t)) == to_vector(cast(hv[i], t)));
    }
  }
  // i64 values beyond 2^53 survive a same-dtype device copy (raw words, not through double).
  Tensor big = from_vector({0, 1, 2}, {3}, DType::i64);
  big.data<int64_t>()[1] = (int64_t(1) << 62) + 1;
  const Tensor big_dev = on_gpu(big);
  CHECK(to_device(contiguous_copy(view::expand(view::slice(big_dev, 0, 1, 2), {4})), Device::cpu).data<int64_t>()[3] == (int64_t(1) << 62) + 1);
  // Fill of a strided view writes exactly the view's elements.
  Tensor h = zeros({4, 6}), d = zeros({4, 6}, DType::f32, Device::cuda);
  fill(view::slice(h, 1, 0, 6, 2), 2.5);
  fill(view::slice(d, 1, 0, 6, 2), 2.5);
  CHECK(to_vector(d) == to_vector(h));
  fill(d, -1.0 / 3.0);
  fill(h, -1.0 / 3.0);
  CHECK(to_vector(d) == to_vector(h));
}

// The copies' two own kernels (kernels/cuda/copy.cu): runs moved as 16-, 8- or 4-byte words, and
// tiled transposes. Each layout below is chosen to take one branch of the planning (word width, a
// pointer or stride that forbids the wider word, broadcast rows, ragged tiles, more batch entries than
// grid.z), and every result must be the CPU's copy bit for bit; the destination's untouched elements
// (the other half of a concat) must stay as they were.
TEST_CASE("cuda/wide-word and tiled-transpose copies match the CPU bit for bit") {
  if (!have_gpu()) return;
  Generator gen(11);
  auto both = [](const Tensor& host_dst, const Tensor& dev_dst) { CHECK(to_vector(dev_dst) == to_vector(host_dst)); };
  SUBCASE("runs contiguous on both sides: concat halves, any word width, misaligned starts, broadcast rows") {
    for (DType t : {DType::f32, DType::bf16, DType::u8, DType::i64}) {
      for (int64_t c : {256, 6, 7, 12, 1}) {
        for (int64_t start : {0, 1}) {
          CAPTURE(dtype_name(t));
          CAPTURE(c);
          CAPTURE(start);
          const Tensor src = cast(uniform({37, c}, 0, 100, DType::f32, gen), t);
          const Tensor row = cast(uniform({1, c}, 0, 100, DType::f32, gen), t);
          Tensor h = cast(uniform({37, 2 * c + 1}, 0, 100, DType::f32, gen), t);
          Tensor d = on_gpu(h);
          copy_into(view::narrow(h, 1, start, c), src);
          copy_into(view::narrow(d, 1, start, c), on_gpu(src));
          copy_into(view::narrow(h, 1, start + c, c), view::expand(row, {37, c}));
          copy_into(view::narrow(d, 1, start + c, c), view::expand(on_gpu(row), {37, c}));
          both(h, d);
          both(contiguous_copy(view::narrow(h, 1, start, c)), contiguous_copy(view::narrow(d, 1, start, c)));
        }
      }
    }
  }
  SUBCASE("transposes: NCHW -> channels-last and back, ragged tiles, every element width, with the bf16 cast") {
    for (DType t : {DType::f32, DType::bf16, DType::u8, DType::i64}) {
      for (const Shape& shape : {Shape{2, 64, 17, 19}, Shape{1, 33, 47, 1}, Shape{3, 16, 4, 4}, Shape{1, 300, 16, 32}}) {
        CAPTURE(dtype_name(t));
        CAPTURE(shape_str(shape));
        const Tensor h = cast(uniform(shape, 0, 100, DType::f32, gen), t);
        const Tensor d = on_gpu(h);
        both(contiguous_copy(view::permute(h, {0, 2, 3, 1})), contiguous_copy(view::permute(d, {0, 2, 3, 1})));
        both(contiguous_copy(view::permute(h, {0, 3, 1, 2})), contiguous_copy(view::permute(d, {0, 3, 1, 2})));
        both(contiguous_copy(view::permute(h, {1, 0, 3, 2})), contiguous_copy(view::permute(d, {1, 0, 3, 2})));
        // Into a strided destination: a channels-last buffer seen as NCHW.
        Tensor hd = zeros({shape[0], shape[2], shape[3], shape[1]}, t), dd = on_gpu(hd);
        copy_into(view::permute(hd, {0, 3, 1, 2}), h);
        copy_into(view::permute(dd, {0, 3, 1, 2}), d);
        both(hd, dd);
      }
    }
    const Tensor h = normal({2, 48, 20, 24}, 0, 3, DType::f32, gen), d = on_gpu(h);
    both(cast(view::permute(h, {0, 2, 3, 1}), DType::bf16), cast(view::permute(d, {0, 2, 3, 1}), DType::bf16));
    // More batch entries than one grid's z: the kernel's batch loop.
    const Tensor hb = uniform({70000, 16, 16}, -1, 1, DType::f32, gen), db = on_gpu(hb);
    both(contiguous_copy(view::permute(hb, {0, 2, 1})), contiguous_copy(view::permute(db, {0, 2, 1})));
  }
}

TEST_CASE("cuda/autograd accumulates gradients on the device") {
  if (!have_gpu()) return;
  Generator gen(11);
  const Tensor w_host = normal({8, 5}, 0, 0.5, DType::f64, gen).set_requires_grad();
  const Tensor x_host = normal({16, 5}, 0, 1, DType::f64, gen);
  const Tensor w_dev = on_gpu(w_host.detach()).set_requires_grad();
  const Tensor x_dev = on_gpu(x_host);
  for (int rep = 0; rep < 2; ++rep) {  // the second backward adds into the existing .grad
    backward(mean(square(tanh(linear(x_host, w_host)))));
    backward(mean(square(tanh(linear(x_dev, w_dev)))));
  }
  REQUIRE(w_dev.grad().defined());
  CHECK(w_dev.grad().device() == Device::cuda);
  const auto a = to_vector(w_dev.grad()), b = to_vector(w_host.grad());
  double worst = 0, scale = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    worst = std::max(worst, std::abs(a[i] - b[i]));
    scale = std::max(scale, std::abs(b[i]));
  }
  // f64 through another summation order: ~1e-16 relative per term, far under this bound.
  CHECK(worst <= 1e-12 * std::max(scale, 1.0));
  CHECK(scale > 0);
}

TEST_CASE("cuda/fused multi-tensor AdamW is the CPU update bit for bit") {
  if (!have_gpu()) return;
  Generator gen(3);
  std::vector<Tensor> p, g, m, v;
  std::vector<Tensor> pd, gd, md, vd;
  std::vector<cuda::AdamWTensors> entries;
  const std::vector<Shape> shapes = {{3, 7}, {5000}, {1}, {2, 3, 700}};  // chunk boundaries and a tiny one
  for (size_t i = 0; i < shapes.size(); ++i) {
    p.push_back(normal(shapes[i], 0, 1, DType::f32, gen));
    g.push_back(normal(shapes[i], 0, 1, DType::f32, gen));
    m.push_back(normal(shapes[i], 0, 0.1, DType::f32, gen));
    v.push_back(uniform(shapes[i], 0, 0.1, DType::f32, gen));
    pd.push_back(on_gpu(p[i]));
    gd.push_back(on_gpu(g[i]));
    md.push_back(on_gpu(m[i]));
    vd.push_back(on_gpu(v[i]));
    entries.push_back({pd[i], gd[i], md[i], vd[i], i % 2 ? 0.0 : 0.05});
  }
  for (int64_t step = 1; step <= 3; ++step) {
    const cpu::AdamWStep s{1e-3, 0.9, 0.999, 1e-8, 0.0, step};
    for (size_t i = 0; i < shapes.size(); ++i) {
      cpu::AdamWStep si = s;
      si.weight_decay = i % 2 ? 0.0 : 0.05;
      cpu::adamw_update(si, p[i], g[i], m[i], v[i]);
    }
    cuda::adamw_update_multi(s, entries);
  }
  for (size_t i = 0; i < shapes.size(); ++i) {
    CAPTURE(i);
    CHECK(to_vector(pd[i]) == to_vector(p[i]));
    CHECK(to_vector(md[i]) == to_vector(m[i]));
    CHECK(to_vector(vd[i]) == to_vector(v[i]));
  }
}

TEST_CASE("cuda/sum_of_squares matches the CPU and repeats bit for bit") {
  if (!have_gpu()) return;
  Generator gen(5);
  const Tensor x = normal({1000, 77}, 0, 2, DType::f32, gen);
  const Tensor xd = on_gpu(x);
  const double a = cuda::sum_of_squares(xd), b = cuda::sum_of_squares(xd), ref = cpu::sum_of_squares(x);
  CHECK(a == b);
  CHECK(std::abs(a - ref) <= 1e-12 * ref);  // both accumulate f32 squares (exact in double) in double
  CHECK(cuda::sum_of_squares(view::transpose(xd, 0, 1)) == doctest::Approx(ref).epsilon(1e-12));
}

TEST_CASE("cuda/sum_of_squares of many tensors equals their per-tensor sums added in order") {
  if (!have_gpu()) return;
  Generator gen(6);
  // Sizes around the 16384-element chunk, a strided view, an empty and an undefined tensor.
  std::vector<Tensor> xs = {on_gpu(normal({16384}, 0, 1, DType::f32, gen)), on_gpu(normal({3, 16385}, 0, 3, DType::f32, gen)),
                            Tensor(), on_gpu(normal({0}, 0, 1, DType::f32, gen)),
                            view::transpose(on_gpu(normal({70, 900}, 0, 1, DType::f32, gen)), 0, 1),
                            on_gpu(normal({5}, 0, 1, DType::f64, gen))};
  double expected = 0;
  for (const Tensor& x : xs)
    if (x.defined()) expected += cuda::sum_of_squares(x);
  CHECK(cuda::sum_of_squares(xs) == expected);  // bit for bit
  CHECK(expected > 0);
  CHECK(cuda::sum_of_squares(std::vector<Tensor>{}) == 0.0);
}

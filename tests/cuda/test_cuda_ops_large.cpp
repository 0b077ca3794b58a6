// CUDA-vs-CPU parity at sizes the op tests' small cases do not reach: reductions long enough for
// the block path and wide enough for the per-thread path, rows longer than a block, more elements
// than one grid covers (the grid-stride loops), scatters with many duplicate targets, multi-chunk
// layer_norm column sums; and determinism: the same inputs give the same bits on a second run.
// Without a GPU every case says it skipped.
#include <doctest/doctest.h>

#include <cmath>

#include "autograd/ops/ops.h"
#include "kernels/cuda/runtime.h"
#include "cuda/have_gpu.h"
#include "ops/op_harness.h"
#include "tensor/random.h"
#include "tensor/view.h"

using namespace vigt;
using vigt::test::have_gpu;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

OpCase make(const std::string& name, std::vector<InputSpec> inputs, test::OpFn op, double rtol, double atol) {
  OpCase c;
  c.name = name;
  c.inputs = std::move(inputs);
  c.op = std::move(op);
  c.rtol = rtol;
  c.atol = atol;
  return c;
}

Tensor random_index(const Shape& shape, int64_t bound, uint64_t seed) {
  Generator gen(seed);
  Tensor u = uniform(shape, 0, double(bound) - 1e-9, DType::f64, gen);
  std::vector<double> v = to_vector(u);
  for (double& x : v) x = std::floor(x);
  return from_vector(v, shape, DType::i64);
}

void run_all(const std::vector<OpCase>& cases) {
  for (const OpCase& c : cases) {
    CAPTURE(c.name);
    const auto errors = test::cuda_parity_errors(c);
    for (const auto& e : errors) FAIL_CHECK(e);
    CHECK(errors.empty());
  }
}

}  // namespace

// Tolerances (the harness doubles them for two independent f32 runs, see op_harness.cpp):
//  - sums, means, max: both devices accumulate in double and round once to f32, so they agree to
//    ~1 ulp (6e-8 relative) plus the double accumulation error (n * 1.1e-16 * sum|x| < 1e-9 here);
//  - softmax / layer_norm: a few f32 roundings around CUDA's and glibc's exp (<= 2 ulp each): 2e-6;
//  - matmul / linear / conv / resize (f32 FMA chains of length K): the error of a length-K f32 dot
//    product of values in [-1, 1] is ~sqrt(K) * 6e-8 * |terms| in practice (K * 6e-8 * sum|a b| at
//    worst); K <= 512 here gives <= 2e-5 typical, so 1e-4 absolute + 1e-5 relative is ~5 sigma.
TEST_CASE("cuda/large reductions, rows and grid-stride loops agree with the CPU") {
  if (!have_gpu()) return;
  using In = const std::vector<Tensor>&;
  run_all({
      make("sum rows [300, 2000]", {InputSpec{{300, 2000}}}, [](In in) { return sum(in[0], {1}); }, 1e-7, 1e-7),
      make("sum cols [5000, 300]", {InputSpec{{5000, 300}}}, [](In in) { return sum(in[0], {0}); }, 1e-7, 1e-7),
      make("sum cols wide [64, 8192]", {InputSpec{{64, 8192}}}, [](In in) { return sum(in[0], {0}); }, 1e-7, 1e-7),
      // Long sums into few outputs: the column-strip kernel (kernels/cuda/reduce.cu), a ragged last chunk.
      make("sum cols long [150001, 32] (bias gradient)", {InputSpec{{150001, 32}}}, [](In in) { return sum(in[0], {0}); }, 1e-7, 1e-7),
      make("sum outer [9000, 3, 5] over dim 0", {InputSpec{{9000, 3, 5}}}, [](In in) { return sum(in[0], {0}); }, 1e-7, 1e-7),
      make("mean all [3, 70000]", {InputSpec{{3, 70000}}}, [](In in) { return mean(in[0]); }, 1e-7, 1e-7),
      make("max mid [40, 3000, 5]", {InputSpec{{40, 3000, 5}}}, [](In in) { return max(in[0], {1}); }, 0, 0),
      make("var [400, 700]", {InputSpec{{400, 700}}}, [](In in) { return var(in[0], {1}, 1, false); }, 2e-6, 1e-7),
      make("softmax rows of 5000", {InputSpec{{64, 5000}, -4, 4}}, [](In in) { return softmax(in[0], -1); }, 2e-6, 1e-10),
      make("log_softmax dim 0", {InputSpec{{3000, 7}, -4, 4}}, [](In in) { return log_softmax(in[0], 0); }, 2e-6, 2e-6),
      make("layer_norm [300, 1000] (multi-chunk dw/db)", {InputSpec{{300, 1000}}, InputSpec{{1000}}, InputSpec{{1000}}},
           [](In in) { return layer_norm(in[0], in[1], in[2], 1e-5); }, 2e-6, 1e-6),
      make("add broadcast, 24M elements", {InputSpec{{200, 1, 300}, -1, 1, true}, InputSpec{{400, 1}, -1, 1, true}},
           [](In in) { return add(in[0], in[1]); }, 0, 0),
      make("gelu 17M elements", {InputSpec{{17000001}, -4, 4, false}}, [](In in) { return gelu(in[0]); }, 2e-6, 1e-7),
  });
}

TEST_CASE("cuda/large products, convolutions, resizes and losses agree with the CPU") {
  if (!have_gpu()) return;
  using In = const std::vector<Tensor>&;
  run_all({
      make("matmul [130, 257] x [257, 190]", {InputSpec{{130, 257}}, InputSpec{{257, 190}}}, [](In in) { return matmul(in[0], in[1]); }, 1e-5, 1e-4),
      make("batched matmul, broadcast b", {InputSpec{{4, 3, 65, 33}}, InputSpec{{33, 129}}}, [](In in) { return matmul(in[0], in[1]); }, 1e-5, 1e-4),
      make("linear [7, 100, 96] -> 200", {InputSpec{{7, 100, 96}}, InputSpec{{200, 96}}, InputSpec{{200}}},
           [](In in) { return linear(in[0], in[1], in[2]); }, 1e-5, 1e-4),
      make("conv2d 3x3 stride 2", {InputSpec{{2, 16, 33, 47}}, InputSpec{{24, 16, 3, 3}}, InputSpec{{24}}},
           [](In in) { return conv2d(in[0], in[1], in[2], {2, 2}, {1, 1}); }, 1e-5, 1e-4),
      make("conv2d 1x1", {InputSpec{{3, 64, 19, 21}}, InputSpec{{32, 64, 1, 1}}}, [](In in) { return conv2d(in[0], in[1]); }, 1e-5, 1e-4),
      make("conv_transpose2d k=s=2", {InputSpec{{2, 16, 17, 23}}, InputSpec{{16, 8, 2, 2}}, InputSpec{{8}}},
           [](In in) { return conv_transpose2d(in[0], in[1], in[2], {2, 2}); }, 1e-5, 1e-4),
      make("bicubic 37x37 -> 64x64 (pos-embed)", {InputSpec{{1, 96, 37, 37}}}, [](In in) { return interpolate_bicubic(in[0], {64, 64}, false); }, 1e-5, 1e-5),
      make("bilinear x2 align_corners", {InputSpec{{2, 8, 45, 31}}}, [](In in) { return interpolate_bilinear_scale(in[0], {2.0, 2.0}, true); }, 1e-5, 1e-5),
      make("antialias 90x160 -> 37x64", {InputSpec{{1, 3, 90, 160}}}, [](In in) { return interpolate_bilinear_antialias(in[0], {37, 64}); }, 1e-5, 1e-5),
      // The DPT's upsampling (wide bands in the backward: each input fed ~16 outputs) and a bilinear
      // downscale without antialias, where some inputs feed no output (empty bands of A^T).
      make("bilinear 64x64 -> 512x512 (DPT)", {InputSpec{{1, 3, 64, 64}}}, [](In in) { return interpolate_bilinear(in[0], {512, 512}, false); }, 1e-5, 1e-5),
      make("bilinear 100x90 -> 23x17 (empty bands)", {InputSpec{{2, 5, 100, 90}}}, [](In in) { return interpolate_bilinear(in[0], {23, 17}, false); }, 1e-5, 1e-5),
      make("bicubic of a strided view", {InputSpec{{2, 6, 30, 40}, -1, 1, true}}, [](In in) { return interpolate_bicubic(narrow(in[0], 3, 5, 30), {45, 61}, true); }, 1e-5, 1e-5),
      make("bce mean [300000]", {InputSpec{{300000}, -6, 6}, InputSpec{{300000}, 0, 1, false}},
           [](In in) { return binary_cross_entropy_with_logits(in[0], in[1], Reduction::mean); }, 1e-6, 1e-7),
  });
}

// A resize reads only each output's taps (kernels/cuda/resize.h): a NaN input reaches some outputs, and
// only outputs the CPU's taps also reach; every other output is finite and the CPU's value.
TEST_CASE("cuda/a NaN in a resize's input stays among the outputs whose taps read it") {
  if (!have_gpu()) return;
  Generator gen(3);
  Tensor h = uniform({1, 2, 40, 50}, -1, 1, DType::f32, gen);
  h.data<float>()[1 * 40 * 50 + 17 * 50 + 23] = std::nanf("");
  const Tensor d = to_device(h, Device::cuda);
  const std::vector<std::pair<Tensor, Tensor>> outs = {
      {interpolate_bilinear(h, {80, 100}, false), interpolate_bilinear(d, {80, 100}, false)},
      {interpolate_bicubic(h, {64, 64}, false), interpolate_bicubic(d, {64, 64}, false)},
      {interpolate_bilinear_antialias(h, {15, 20}), interpolate_bilinear_antialias(d, {15, 20})}};
  for (size_t k = 0; k < outs.size(); ++k) {
    CAPTURE(k);
    const std::vector<double> cpu = to_vector(outs[k].first), gpu = to_vector(outs[k].second);
    REQUIRE(cpu.size() == gpu.size());
    int64_t gpu_nan = 0, outside = 0, differ = 0;
    for (size_t i = 0; i < cpu.size(); ++i) {
      gpu_nan += std::isnan(gpu[i]);
      outside += std::isnan(gpu[i]) && !std::isnan(cpu[i]);
      differ += !std::isnan(cpu[i]) && !(std::abs(gpu[i] - cpu[i]) <= 1e-5 + 1e-5 * std::abs(cpu[i]));
    }
    CHECK(gpu_nan > 0);
    CHECK(gpu_nan < int64_t(cpu.size()) / 20);  // local: a few rows' worth of taps, not whole rows of both planes
    CHECK(outside == 0);
    CHECK(differ == 0);
  }
}

TEST_CASE("cuda/scatters with many duplicate targets agree with the CPU") {
  if (!have_gpu()) return;
  using In = const std::vector<Tensor>&;
  const Tensor idx_rows = random_index({3000}, 50, 1);
  const Tensor idx_gather = random_index({400, 30}, 9, 2);
  OpCase sel = make("index_select 3000 of 50 rows", {InputSpec{{50, 64}}, InputSpec{{}, -1, 1, false, idx_rows}},
                    [](In in) { return index_select(in[0], 0, in[1]); }, 0, 0);
  OpCase gat = make("gather dim 1, 30 of 9", {InputSpec{{400, 9}}, InputSpec{{}, -1, 1, false, idx_gather}},
                    [](In in) { return gather(in[0], 1, in[1]); }, 0, 0);
  OpCase sca = make("scatter_add dim 1", {InputSpec{{400, 9}}, InputSpec{{}, -1, 1, false, idx_gather}, InputSpec{{400, 30}}},
                    [](In in) { return scatter_add(in[0], 1, in[1], in[2]); }, 1e-7, 1e-7);
  OpCase gs = make("grid_sample [2, 8, 37, 53], 61x67 points", {InputSpec{{2, 8, 37, 53}}, InputSpec{{2, 61, 67, 2}, -1.1, 1.1}},
                   [](In in) { return grid_sample(in[0], in[1], GridSamplePadding::zeros, false); }, 1e-6, 1e-7);
  OpCase gsb = make("grid_sample border, align_corners", {InputSpec{{1, 4, 20, 30}}, InputSpec{{1, 150, 90, 2}, -1.2, 1.2}},
                    [](In in) { return grid_sample(in[0], in[1], GridSamplePadding::border, true); }, 1e-6, 1e-7);
  run_all({sel, gat, sca, gs, gsb});
}

TEST_CASE("cuda/grid_sample of points (a 1 x P grid) is channels-last and gives the CPU's bits, forward and backward") {
  if (!have_gpu()) return;
  Generator gen(11);
  // 70 channels: two full warps of lanes and a partial third; x read as given (NCHW: copied to
  // channels-last inside), as a non-contiguous view, and already channels-last (read in place).
  const Tensor big = uniform({2, 75, 33, 41}, -1, 1, DType::f32, gen);
  const Tensor x = contiguous(narrow(big, 1, 3, 70)), grid = uniform({2, 1, 5000, 2}, -1.1, 1.1, DType::f32, gen);
  const Tensor w = uniform({2, 70, 1, 5000}, -1, 1, DType::f32, gen);
  for (const bool border : {false, true}) {
    const GridSamplePadding pad = border ? GridSamplePadding::border : GridSamplePadding::zeros;
    CAPTURE(border);
    const Tensor xh = x.detach().set_requires_grad(), gh = grid.detach().set_requires_grad();
    const Tensor want = grid_sample(xh, gh, pad, false);
    backward(want, w);
    const std::vector<double> want_gx = to_vector(xh.grad()), want_gg = to_vector(gh.grad());
    const Tensor big_d = to_device(big, Device::cuda);
    const Tensor cl = permute(to_device(contiguous(permute(x, {0, 2, 3, 1})), Device::cuda), {0, 3, 1, 2});
    for (const Tensor& xd_view : {to_device(x, Device::cuda), narrow(big_d, 1, 3, 70), cl}) {
      const Tensor xd = xd_view.detach().set_requires_grad(), gd = to_device(grid, Device::cuda).set_requires_grad();
      const Tensor got = grid_sample(xd, gd, pad, false);
      CHECK(got.stride(1) == 1);  // the channels-last path was taken
      CHECK(got.stride(3) == 70);
      CHECK(to_vector(got) == to_vector(want));
      backward(got, to_device(w, Device::cuda));
      CHECK(to_vector(xd.grad()) == want_gx);
      const std::vector<double> gg = to_vector(gd.grad());
      double worst = 0;  // grad_grid sums over channels in double on both, in the same order
      for (size_t i = 0; i < gg.size(); ++i) worst = std::max(worst, std::abs(gg[i] - want_gg[i]) / (1e-6 + std::abs(want_gg[i])));
      CHECK(worst < 1e-6);
      // The gradient channels-last too, as the decoder hands it back (its [N, P, C] view of the
      // samples, select's backward a view): the same bits for both gradients.
      const Tensor xd2 = xd_view.detach().set_requires_grad(), gd2 = to_device(grid, Device::cuda).set_requires_grad();
      const Tensor got2 = permute(select(grid_sample(xd2, gd2, pad, false), 2, 0), {0, 2, 1});  // [N, P, C]
      backward(got2, contiguous(permute(select(to_device(w, Device::cuda), 2, 0), {0, 2, 1})));
      CHECK(to_vector(xd2.grad()) == want_gx);
      CHECK(to_vector(gd2.grad()) == gg);  // the same sums in the same order as above
    }
  }
}

TEST_CASE("cuda/backward kernels are deterministic, and grid_sample's input gradient is the CPU's bit for bit") {
  if (!have_gpu()) return;
  Generator gen(9);
  const Tensor x = uniform({2, 8, 37, 53}, -1, 1, DType::f32, gen), grid = uniform({2, 61, 67, 2}, -1.1, 1.1, DType::f32, gen);
  const Tensor w = uniform({2, 8, 61, 67}, -1, 1, DType::f32, gen);
  auto grads = [&](Device dev) {
    const Tensor xd = to_device(x, dev).set_requires_grad(), gd = to_device(grid, dev).set_requires_grad();
    backward(grid_sample(xd, gd), to_device(w, dev));
    return std::pair{to_vector(xd.grad()), to_vector(gd.grad())};
  };
  const auto a = grads(Device::cuda), b = grads(Device::cuda), host = grads(Device::cpu);
  CHECK(a.first == b.first);
  CHECK(a.second == b.second);
  CHECK(a.first == host.first);  // same order of the same roundings (grid_sample.h)
  // Layer norm's dw/db and a column sum: fixed splits, so a second run repeats the bits.
  const Tensor xl = uniform({700, 300}, -1, 1, DType::f32, gen), wl = uniform({300}, -1, 1, DType::f32, gen);
  auto ln = [&] {
    const Tensor xd = to_device(xl, Device::cuda).set_requires_grad(), wd = to_device(wl, Device::cuda).set_requires_grad();
    backward(sum(mul(layer_norm(xd, wd, Tensor(), 1e-5), xd)));
    return std::pair{to_vector(xd.grad()), to_vector(wd.grad())};
  };
  const auto l1 = ln(), l2 = ln();
  CHECK(l1.first == l2.first);
  CHECK(l1.second == l2.second);
  const Tensor cols = to_device(uniform({150001, 40}, -1, 1, DType::f32, gen), Device::cuda);
  CHECK(to_vector(sum(cols, {0})) == to_vector(sum(cols, {0})));  // the column strips' fixed chunks
}

TEST_CASE("cuda/residual_fc_stack over more tiles than CTAs agrees with the CPU and repeats its bits") {
  if (!have_gpu()) return;
  // 40000 rows: 313 tiles of 128 rows on at most 256 CTAs, so some CTAs sum two tiles into their partial.
  using In = const std::vector<Tensor>&;
  const int64_t M = 40000, W = 32, K = 5;
  auto stack = [](In in) { return residual_fc_stack(in[0], in[1], in[2], in[3], in[4], in[5], in[6], in[7], true); };
  const std::vector<InputSpec> inputs = {InputSpec{{M, W}},           InputSpec{{M, K * W}},          InputSpec{{K * W, W}, -0.25, 0.25},
                                         InputSpec{{K * W}, -0.25, 0.25}, InputSpec{{K * W, W}, -0.25, 0.25}, InputSpec{{K * W}, -0.25, 0.25},
                                         InputSpec{{1, W}, -0.5, 0.5},    InputSpec{{1}, -0.5, 0.5}};
  // The f32 forward as the op test argues (tests/ops/test_residual_fc_stack.cpp); the f64 gradients sum
  // 40000 rows in other orders on the two devices: 1e-9 relative covers it.
  run_all({make("residual_fc_stack [40000, 32] K 5", inputs, stack, 2e-5, 2e-5)});
  Generator gen(12);
  std::vector<Tensor> leaves;
  for (const InputSpec& s : inputs) leaves.push_back(to_device(uniform(s.shape, s.lo, s.hi, DType::f32, gen), Device::cuda));
  const Tensor wy = to_device(uniform({M, 1}, -1, 1, DType::f32, gen), Device::cuda);
  auto grads = [&] {
    std::vector<Tensor> in;
    for (const Tensor& l : leaves) in.push_back(l.detach().set_requires_grad());
    backward(stack(in), wy);
    std::vector<std::vector<double>> g;
    for (const Tensor& t : in) g.push_back(to_vector(t.grad()));
    return g;
  };
  CHECK(grads() == grads());  // per-CTA partials added in CTA order: no atomics, the same bits
}

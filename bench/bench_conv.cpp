// Convolution benchmarks: vigt's conv2d / conv_transpose2d kernels (kernels/cpu/conv.h) against, in the
// same run, the GEMM they are equivalent to (our own sgemm on the conv's implicit-GEMM M, N, K) and
// oneDNN's convolution, plus the FMA peak from the loop every bench binary shares (fma_peak.h).
//
// Names: <impl>/<op>/<kernel>[s<stride>]/<C>-><O>/<H>x<W>/<pass>/threads:<t>, with H x W the input
// plane, pass fwd (forward), bwd_data (input gradient) or bwd_weight (weight gradient), impl one of
//   vigt/conv2d, vigt/conv_transpose2d    our kernels, NCHW, one image
//   vigt/sgemm_equiv                      cpu::sgemm on the same product: fwd M=O N=Ho*Wo K=C*kh*kw (NN);
//                                         bwd_data M=C N=H*W K=O*kh*kw (NN; stride > 1: M=C*kh*kw
//                                         N=Ho*Wo K=O, the col2im form); bwd_weight M=O N=C*kh*kw
//                                         K=Ho*Wo (NT, B = the column matrix as stored). Transposed
//                                         (k = s): fwd M=O*k*k N=H*W K=C, and likewise (Runner).
//   onednn/conv2d                         oneDNN 2.x convolution, layouts of its choice (format_tag::any:
//                                         blocked nChw16c), reorders not timed - its best case
// e.g. vigt/conv2d/3x3/256->256/64x64/fwd/threads:2 and vigt/sgemm_equiv/3x3/256->256/64x64/fwd/threads:2.
// Counters: GFLOPS (2 x multiply-adds of the conv, over the wall time of the timed loop), wall_ms,
// peak_frac. oneDNN missing at configure time: onednn/* skipped with a message on stderr.
#include <benchmark/benchmark.h>
#include <omp.h>

#include <cstdio>
#include <memory>
#include <unordered_map>
#include <random>
#include <string>
#include <vector>

#include "fma_peak.h"
#include "kernels/cpu/conv.h"
#include "kernels/cpu/gemm.h"
#include "tensor/tensor.h"

#if VIGT_HAVE_DNNL
#include <oneapi/dnnl/dnnl.hpp>
#endif

namespace {

using vigt::DType;
using vigt::Tensor;
using vigt::bench::bench_peak;
using vigt::bench::set_counters;
using vigt::cpu::Conv2dGeometry;
using vigt::cpu::Trans;

enum class Pass { fwd, bwd_data, bwd_weight };
enum class Impl { vigt, sgemm_equiv, onednn };

const char* pass_name(Pass p) { return p == Pass::fwd ? "fwd" : p == Pass::bwd_data ? "bwd_data" : "bwd_weight"; }

struct ConvCase {
  int64_t c, o, h, w;  // in channels, out channels, input plane
  int64_t k, s, p;     // square kernel, stride, padding
  bool transposed;     // conv_transpose2d (k = s, p = 0): C -> O upsampled by s
  bool bias;
  int64_t ho() const { return transposed ? (h - 1) * s + k : (h + 2 * p - k) / s + 1; }
  int64_t wo() const { return transposed ? (w - 1) * s + k : (w + 2 * p - k) / s + 1; }
  double flops() const {  // 2 x the multiply-adds of one pass (all three passes do the same number)
    const double px = transposed ? double(h * w) : double(ho() * wo());
    return 2.0 * double(c) * double(o) * double(k * k) * px;
  }
  // The GEMM each pass is equivalent to (the product our kernel runs, as one plain sgemm).
  void gemm_shape(Pass pass, int64_t& m, int64_t& n, int64_t& kk, bool& nt) const {
    const int64_t in_px = h * w, out_px = ho() * wo(), taps = k * k;
    nt = pass == Pass::bwd_weight;
    if (transposed) {  // k = s: col [O*k*k, H*W] = W^T x, then a permutation (col2im without overlap)
      switch (pass) {
        case Pass::fwd: m = o * taps, n = in_px, kk = c; break;
        case Pass::bwd_data: m = c, n = in_px, kk = o * taps; break;
        case Pass::bwd_weight: m = c, n = o * taps, kk = in_px; break;
      }
      return;
    }
    switch (pass) {
      case Pass::fwd: m = o, n = out_px, kk = c * taps; break;
      // Stride 1: the input gradient is itself a conv (of grad_out, flipped kernel): M = C, N = H*W.
      // Stride > 1: grad_col = W^T grad_out, then col2im.
      case Pass::bwd_data:
        if (s == 1) m = c, n = in_px, kk = o * taps;
        else m = c * taps, n = out_px, kk = o;
        break;
      case Pass::bwd_weight: m = o, n = c * taps, kk = out_px; break;
    }
  }
  std::string name(const char* impl, Pass pass, int threads) const {
    std::string kern = std::to_string(k) + "x" + std::to_string(k);
    if (s > 1) kern += std::string("s") + std::to_string(s);
    std::string op = std::string(impl) + (std::string(impl) == "vigt/sgemm_equiv" ? "" : transposed ? "/conv_transpose2d" : "/conv2d");
    return op + "/" + kern + "/" + std::to_string(c) + "->" + std::to_string(o) + "/" + std::to_string(h) + "x" + std::to_string(w) + "/" +
           pass_name(pass) + "/threads:" + std::to_string(threads);
  }
};

Tensor random_tensor(const vigt::Shape& shape, uint32_t seed) {
  Tensor t = vigt::empty(shape, DType::f32);
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  float* p = t.data<float>();
  for (int64_t i = 0; i < t.numel(); ++i) p[i] = u(rng);
  return t;
}

// Runs one pass of one case repeatedly; the buffers are allocated once, before timing.
struct Runner {
  ConvCase cs;
  Pass pass;
  Conv2dGeometry g;
  Tensor x, w, b, y, gy, gx, gw, gb;
  std::vector<float> ga, gb_mat, gc;  // sgemm_equiv operands
  int64_t m = 0, n = 0, kk = 0;
  bool nt = false;

  Runner(const ConvCase& c, Pass p, Impl impl) : cs(c), pass(p) {
    g.kh = g.kw = cs.k, g.sh = g.sw = cs.s, g.ph = g.pw = cs.p;
    if (impl == Impl::sgemm_equiv) {
      cs.gemm_shape(pass, m, n, kk, nt);
      ga.resize(size_t(m * kk)), gb_mat.resize(size_t(kk * n)), gc.resize(size_t(m * n));
      std::mt19937 rng(3);
      std::uniform_real_distribution<float> u(-1.0f, 1.0f);
      for (float& v : ga) v = u(rng);
      for (float& v : gb_mat) v = u(rng);
      return;
    }
    x = random_tensor({1, cs.c, cs.h, cs.w}, 1);
    w = cs.transposed ? random_tensor({cs.c, cs.o, cs.k, cs.k}, 2) : random_tensor({cs.o, cs.c, cs.k, cs.k}, 2);
    b = random_tensor({cs.o}, 3);
    y = vigt::empty({1, cs.o, cs.ho(), cs.wo()}, DType::f32);
    gy = random_tensor({1, cs.o, cs.ho(), cs.wo()}, 4);
    gx = vigt::empty(x.shape(), DType::f32);
    gw = vigt::empty(w.shape(), DType::f32);
    gb = vigt::empty({cs.o}, DType::f32);
  }

  void run_vigt() {
    const Tensor bias = cs.bias ? b : Tensor();
    const Tensor gbias = cs.bias ? gb : Tensor();
    if (cs.transposed) {
      if (pass == Pass::fwd) vigt::cpu::conv_transpose2d_forward(x, w, bias, g, y);
      else if (pass == Pass::bwd_data) vigt::cpu::conv_transpose2d_backward(gy, x, w, g, gx, Tensor(), Tensor());
      else vigt::cpu::conv_transpose2d_backward(gy, x, w, g, Tensor(), gw, gbias);
      return;
    }
    if (pass == Pass::fwd) vigt::cpu::conv2d_forward(x, w, bias, g, y);
    else if (pass == Pass::bwd_data) vigt::cpu::conv2d_backward(gy, x, w, g, gx, Tensor(), Tensor());
    else vigt::cpu::conv2d_backward(gy, x, w, g, Tensor(), gw, gbias);
  }

  void run_gemm() {
    vigt::cpu::sgemm(Trans::no, nt ? Trans::yes : Trans::no, m, n, kk, 1.0f, ga.data(), kk, gb_mat.data(), nt ? kk : n, 0.0f, gc.data(), n);
  }
};

#if VIGT_HAVE_DNNL
// oneDNN convolution (forward_training, bwd data, bwd weights), layouts chosen by oneDNN.
struct DnnlRunner {
  dnnl::engine engine{dnnl::engine::kind::cpu, 0};
  dnnl::stream stream{engine};
  dnnl::primitive prim;
  std::unordered_map<int, dnnl::memory> args;

  DnnlRunner(const ConvCase& cs, Pass pass) {
    using dt = dnnl::memory::data_type;
    using tag = dnnl::memory::format_tag;
    const dnnl::memory::dims src{1, cs.c, cs.h, cs.w}, wei{cs.o, cs.c, cs.k, cs.k}, bia{cs.o}, dst{1, cs.o, cs.ho(), cs.wo()};
    const dnnl::memory::dims strides{cs.s, cs.s}, pad{cs.p, cs.p};
    const dnnl::memory::desc src_md(src, dt::f32, tag::any), wei_md(wei, dt::f32, tag::any), dst_md(dst, dt::f32, tag::any);
    const dnnl::memory::desc bia_md(bia, dt::f32, tag::a);
    const dnnl::convolution_forward::desc fd =
        cs.bias ? dnnl::convolution_forward::desc(dnnl::prop_kind::forward_training, dnnl::algorithm::convolution_direct, src_md, wei_md,
                                                  bia_md, dst_md, strides, pad, pad)
                : dnnl::convolution_forward::desc(dnnl::prop_kind::forward_training, dnnl::algorithm::convolution_direct, src_md, wei_md,
                                                  dst_md, strides, pad, pad);
    const dnnl::convolution_forward::primitive_desc fpd(fd, engine);
    auto mem = [&](const dnnl::memory::desc& md) {
      dnnl::memory m(md, engine);
      float* p = static_cast<float*>(m.get_data_handle());
      std::mt19937 rng(7);
      std::uniform_real_distribution<float> u(-1.0f, 1.0f);
      for (size_t i = 0; i < md.get_size() / sizeof(float); ++i) p[i] = u(rng);
      return m;
    };
    if (pass == Pass::fwd) {
      prim = dnnl::convolution_forward(fpd);
      args = {{DNNL_ARG_SRC, mem(fpd.src_desc())}, {DNNL_ARG_WEIGHTS, mem(fpd.weights_desc())}, {DNNL_ARG_DST, mem(fpd.dst_desc())}};
      if (cs.bias) args[DNNL_ARG_BIAS] = mem(fpd.bias_desc());
    } else if (pass == Pass::bwd_data) {
      const dnnl::convolution_backward_data::desc bd(dnnl::algorithm::convolution_direct, src_md, wei_md, dst_md, strides, pad, pad);
      const dnnl::convolution_backward_data::primitive_desc bpd(bd, engine, fpd);
      prim = dnnl::convolution_backward_data(bpd);
      args = {{DNNL_ARG_DIFF_SRC, mem(bpd.diff_src_desc())}, {DNNL_ARG_WEIGHTS, mem(bpd.weights_desc())},
              {DNNL_ARG_DIFF_DST, mem(bpd.diff_dst_desc())}};
    } else {
      const dnnl::convolution_backward_weights::desc wd =
          cs.bias ? dnnl::convolution_backward_weights::desc(dnnl::algorithm::convolution_direct, src_md, wei_md, bia_md, dst_md, strides, pad, pad)
                  : dnnl::convolution_backward_weights::desc(dnnl::algorithm::convolution_direct, src_md, wei_md, dst_md, strides, pad, pad);
      const dnnl::convolution_backward_weights::primitive_desc wpd(wd, engine, fpd);
      prim = dnnl::convolution_backward_weights(wpd);
      args = {{DNNL_ARG_SRC, mem(wpd.src_desc())}, {DNNL_ARG_DIFF_WEIGHTS, mem(wpd.diff_weights_desc())},
              {DNNL_ARG_DIFF_DST, mem(wpd.diff_dst_desc())}};
      if (cs.bias) args[DNNL_ARG_DIFF_BIAS] = mem(wpd.diff_bias_desc());
    }
  }
  void run() {
    prim.execute(stream, args);
    stream.wait();
  }
};
#endif

void bench_conv(benchmark::State& state, Impl impl, ConvCase cs, Pass pass, int threads) {
  omp_set_num_threads(threads);
#if VIGT_HAVE_DNNL
  std::unique_ptr<DnnlRunner> dnnl_runner;
  if (impl == Impl::onednn) dnnl_runner = std::make_unique<DnnlRunner>(cs, pass);
#endif
  Runner runner(cs, pass, impl);
  auto once = [&] {
    switch (impl) {
      case Impl::vigt: runner.run_vigt(); break;
      case Impl::sgemm_equiv: runner.run_gemm(); break;
      case Impl::onednn:
#if VIGT_HAVE_DNNL
        dnnl_runner->run();
#endif
        break;
    }
  };
  once();  // warm-up: first touch, packing scratch, the pool's blocks
  const double t0 = omp_get_wtime();
  for (auto _ : state) {
    once();
    benchmark::ClobberMemory();
  }
  const double flops = impl == Impl::sgemm_equiv ? 2.0 * double(runner.m) * double(runner.n) * double(runner.kk) : cs.flops();
  set_counters(state, flops, threads, omp_get_wtime() - t0);
}

void register_all() {
  for (int t : {1, 2})
    benchmark::RegisterBenchmark(("peak/fma/threads:" + std::to_string(t)).c_str(), [t](benchmark::State& s) { bench_peak(s, t); })
        ->Unit(benchmark::kMillisecond);
  // The DPT's convolutions (vigt/dpt_head.cpp; sizes from configs/paper.json and configs/tiny.json, see
  // ../shared/docs/vigt-reference.md 2.5): paper F = 256, levels 32..256 (RCUs), layer_rn 1024 -> 256 at
  // 32^2 and 64^2; tiny F = 32 at 8^2..128^2, layer_rn 128 -> 32. Plus 1x1 (projects, out_conv), the ViT's
  // 14x14/14 patch embedding, the stride-2 resize and the transposed k = s resizes.
  const std::vector<ConvCase> cases = {
      {256, 256, 64, 64, 3, 1, 1, false, true},      // paper refinenet3 RCU
      {256, 256, 128, 128, 3, 1, 1, false, true},    // paper refinenet2 RCU
      {1024, 256, 32, 32, 3, 1, 1, false, false},    // paper layer4_rn
      {1024, 256, 64, 64, 3, 1, 1, false, false},    // paper layer3_rn
      {32, 32, 64, 64, 3, 1, 1, false, true},        // tiny refinenet1 RCU
      {32, 32, 128, 128, 3, 1, 1, false, true},      // tiny output_conv1
      {32, 32, 8, 8, 3, 1, 1, false, true},          // tiny refinenet4 RCU
      {128, 32, 16, 16, 3, 1, 1, false, false},      // tiny layer3_rn
      {1024, 256, 64, 64, 1, 1, 0, false, true},     // paper projects.0
      {32, 32, 128, 128, 1, 1, 0, false, true},      // tiny refinenet1 out_conv
      {3, 1024, 518, 518, 14, 14, 0, false, true},   // paper patch embedding (37 x 37 patches)
      {3, 192, 112, 112, 14, 14, 0, false, true},    // tiny patch embedding (8 x 8)
      {1024, 1024, 64, 64, 3, 2, 1, false, true},    // paper resize_layers.3
      {128, 128, 16, 16, 3, 2, 1, false, true},      // tiny resize_layers.3
      {256, 256, 64, 64, 4, 4, 0, true, true},       // paper resize_layers.0 (ConvT k4 s4)
      {512, 512, 64, 64, 2, 2, 0, true, true},       // paper resize_layers.1 (ConvT k2 s2)
      {32, 32, 16, 16, 4, 4, 0, true, true},         // tiny resize_layers.0
  };
  for (const ConvCase& cs : cases)
    for (Pass pass : {Pass::fwd, Pass::bwd_data, Pass::bwd_weight}) {
      if (cs.c == 3 && pass == Pass::bwd_data) continue;  // the image needs no gradient
      for (int t : {1, 2})
        for (Impl impl : {Impl::vigt, Impl::sgemm_equiv, Impl::onednn}) {
#if !VIGT_HAVE_DNNL
          if (impl == Impl::onednn) continue;
#endif
          if (impl == Impl::onednn && cs.transposed) continue;  // oneDNN's deconvolution is not wired up here
          const char* iname = impl == Impl::vigt ? "vigt" : impl == Impl::sgemm_equiv ? "vigt/sgemm_equiv" : "onednn";
          benchmark::RegisterBenchmark(cs.name(iname, pass, t).c_str(), [=](benchmark::State& s) { bench_conv(s, impl, cs, pass, t); })
              ->Unit(benchmark::kMillisecond);
        }
    }
}

}  // namespace

int main(int argc, char** argv) {
  return vigt::bench::run_benchmarks(argc, argv, "bench_conv", register_all, {
#if !VIGT_HAVE_DNNL
    "oneDNN was not found at configure time (libdnnl-dev); onednn/* skipped",
#endif
  });
}

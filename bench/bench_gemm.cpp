// SGEMM benchmarks: vigt's GEMM (and its teaching ladder) against oneDNN, OpenBLAS and Eigen measured in
// the same run, plus the machine's FMA peak from a loop in this same binary.
//
// Names: <implementation>/<op>/<transposes>/<m>x<n>x<k>/threads:<t>, e.g. vigt/sgemm/NN/1024x1024x1024/threads:2;
// batched: <impl>/sgemm_batched/NN/<batch>x<m>x<n>x<k>/threads:<t>. Counters: GFLOPS (2 m n k per product,
// over the wall time of the timed loop) and peak_frac = GFLOPS / the FMA peak on as many threads, calibrated at start-up by the same loop
// as peak/fma/threads:<t>.
// Baselines not found at configure time are skipped with a message on stderr (stdout stays clean JSON
// with --benchmark_format=json). See bench/NOTES.md for the command and the figures.
#include <benchmark/benchmark.h>
#include <immintrin.h>
#include <omp.h>

#include <Eigen/Core>
#include <cstdio>
#include <map>
#include <random>
#include <string>
#include <vector>

#include "fma_peak.h"
#include "kernels/cpu/gemm.h"

#if VIGT_HAVE_DNNL
#include <oneapi/dnnl/dnnl.h>
#include <oneapi/dnnl/dnnl.hpp>
#endif
#if VIGT_HAVE_OPENBLAS
#include <cblas.h>
#endif

namespace {

using vigt::cpu::GemmVariant;
using vigt::cpu::Trans;

struct Case {
  int64_t m, n, k;
  bool nt;          // B stored n x k (op(B) = B^T), else k x n
  bool tn = false;  // A stored k x m (op(A) = A^T), else m x k: a Linear's weight gradient g^T x
};

// 64-byte aligned, as the engine's tensors are (tensor/allocator.h): a plain std::vector of this size comes
// from mmap at 16 bytes past a page, so every 64-byte vector load would straddle two cache lines
// (96 batched 64^3 products: ~10 % slower for vigt's no-pack path that way, bench/NOTES.md session 15).
template <typename T>
struct Aligned64 {
  using value_type = T;
  Aligned64() = default;
  template <typename U>
  Aligned64(const Aligned64<U>&) {}
  T* allocate(size_t n) { return static_cast<T*>(::operator new(n * sizeof(T), std::align_val_t(64))); }
  void deallocate(T* p, size_t) { ::operator delete(p, std::align_val_t(64)); }
  bool operator==(const Aligned64&) const { return true; }
};

// Inputs and output of one case, allocated once per benchmark and reused by every iteration.
struct Buffers {
  std::vector<float, Aligned64<float>> a, b, c;
  Buffers(size_t na, size_t nb, size_t nc) : a(na), b(nb), c(nc) {
    std::mt19937 rng(1);
    std::uniform_real_distribution<float> u(-1.0f, 1.0f);
    for (float& x : a) x = u(rng);
    for (float& x : b) x = u(rng);
    for (float& x : c) x = u(rng);
  }
};

using vigt::bench::bench_peak;
using vigt::bench::set_counters;

// --- implementations ------------------------------------------------------------------------------
enum class Impl { vigt, vigt_naive, vigt_blocked, vigt_packed, vigt_simd, onednn, openblas, eigen };

const char* impl_name(Impl impl) {
  switch (impl) {
    case Impl::vigt: return "vigt";
    case Impl::vigt_naive: return "vigt-naive";
    case Impl::vigt_blocked: return "vigt-blocked";
    case Impl::vigt_packed: return "vigt-packed";
    case Impl::vigt_simd: return "vigt-simd";
    case Impl::onednn: return "onednn";
    case Impl::openblas: return "openblas";
    case Impl::eigen: return "eigen";
  }
  return "?";
}

GemmVariant variant_of(Impl impl) {
  switch (impl) {
    case Impl::vigt_naive: return GemmVariant::naive;
    case Impl::vigt_blocked: return GemmVariant::blocked;
    case Impl::vigt_packed: return GemmVariant::packed;
    case Impl::vigt_simd: return GemmVariant::simd;
    default: return GemmVariant::best;
  }
}

using RowMajor = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// One product C = A op(B), all row-major and tightly packed.
void run_once(Impl impl, const Case& cs, const float* a, const float* b, float* c) {
  const int64_t m = cs.m, n = cs.n, k = cs.k;
  const int64_t lda = cs.tn ? m : k, ldb = cs.nt ? k : n;
  switch (impl) {
    case Impl::onednn:
#if VIGT_HAVE_DNNL
      dnnl_sgemm(cs.tn ? 'T' : 'N', cs.nt ? 'T' : 'N', m, n, k, 1.0f, a, lda, b, ldb, 0.0f, c, n);
#endif
      return;
    case Impl::openblas:
#if VIGT_HAVE_OPENBLAS
      cblas_sgemm(CblasRowMajor, cs.tn ? CblasTrans : CblasNoTrans, cs.nt ? CblasTrans : CblasNoTrans, int(m), int(n),
                  int(k), 1.0f, a, int(lda), b, int(ldb), 0.0f, c, int(n));
#endif
      return;
    case Impl::eigen: {
      Eigen::Map<RowMajor> mc(c, m, n);
      if (cs.tn) {
        mc.noalias() = Eigen::Map<const RowMajor>(a, k, m).transpose() * Eigen::Map<const RowMajor>(b, k, n);
        return;
      }
      Eigen::Map<const RowMajor> ma(a, m, k);
      if (cs.nt)
        mc.noalias() = ma * Eigen::Map<const RowMajor>(b, n, k).transpose();
      else
        mc.noalias() = ma * Eigen::Map<const RowMajor>(b, k, n);
      return;
    }
    default:
      vigt::cpu::sgemm(cs.tn ? Trans::yes : Trans::no, cs.nt ? Trans::yes : Trans::no, m, n, k, 1.0f, a, lda, b, ldb,
                       0.0f, c, n,
                       variant_of(impl));
  }
}

void set_threads(Impl impl, int threads) {
  omp_set_num_threads(threads);
  Eigen::setNbThreads(threads);
#if VIGT_HAVE_OPENBLAS
  openblas_set_num_threads(impl == Impl::openblas ? threads : 1);
#endif
}

void bench_sgemm(benchmark::State& state, Impl impl, Case cs, int threads) {
  set_threads(impl, threads);
  Buffers buf(size_t(cs.m * cs.k), size_t(cs.k * cs.n), size_t(cs.m * cs.n));
  run_once(impl, cs, buf.a.data(), buf.b.data(), buf.c.data());  // warm-up: first-touch, packing buffers
  const double t0 = omp_get_wtime();
  for (auto _ : state) {
    run_once(impl, cs, buf.a.data(), buf.b.data(), buf.c.data());
    benchmark::ClobberMemory();
  }
  const double wall = omp_get_wtime() - t0;
  set_counters(state, 2.0 * double(cs.m) * double(cs.n) * double(cs.k), threads, wall);
}

// `batch` products A_i op(B_i) (a separate B per product, as in per-head attention).
struct BatchedRunner {
  Impl impl;
  Case cs;
  int64_t batch;
  int threads;
#if VIGT_HAVE_DNNL
  dnnl::engine engine{dnnl::engine::kind::cpu, 0};
  dnnl::stream stream{engine};
  dnnl::matmul matmul;
  dnnl::memory ma, mb, mc;
#endif

  BatchedRunner(Impl i, Case c, int64_t bt, int t, float* a, float* b, float* cc) : impl(i), cs(c), batch(bt), threads(t) {
#if VIGT_HAVE_DNNL
    if (impl == Impl::onednn) {
      using dt = dnnl::memory::data_type;
      using tag = dnnl::memory::format_tag;
      const dnnl::memory::desc a_md({batch, cs.m, cs.k}, dt::f32, tag::abc);
      const dnnl::memory::desc b_md({batch, cs.k, cs.n}, dt::f32, cs.nt ? tag::acb : tag::abc);
      const dnnl::memory::desc c_md({batch, cs.m, cs.n}, dt::f32, tag::abc);
      const dnnl::matmul::primitive_desc pd(dnnl::matmul::desc(a_md, b_md, c_md), engine);
      matmul = dnnl::matmul(pd);
      ma = dnnl::memory(a_md, engine, a);
      mb = dnnl::memory(b_md, engine, b);
      mc = dnnl::memory(c_md, engine, cc);
    }
#endif
  }

  void run(const float* a, const float* b, float* c) {
    const int64_t sa = cs.m * cs.k, sb = cs.k * cs.n, sc = cs.m * cs.n, ldb = cs.nt ? cs.k : cs.n;
    switch (impl) {
      case Impl::onednn:
#if VIGT_HAVE_DNNL
        matmul.execute(stream, {{DNNL_ARG_SRC, ma}, {DNNL_ARG_WEIGHTS, mb}, {DNNL_ARG_DST, mc}});
        stream.wait();
#endif
        return;
      case Impl::openblas:
      case Impl::eigen: {
        // These libraries have no batched SGEMM: one product per thread at a time, each single-threaded.
        const Impl one = impl;
#pragma omp parallel for num_threads(threads) schedule(static)
        for (int64_t i = 0; i < batch; ++i) run_once(one, cs, a + i * sa, b + i * sb, c + i * sc);
        return;
      }
      default:
        vigt::cpu::sgemm_batched(Trans::no, cs.nt ? Trans::yes : Trans::no, cs.m, cs.n, cs.k, 1.0f, a, cs.k, sa, b,
                                 ldb, sb, 0.0f, c, cs.n, sc, batch, variant_of(impl));
    }
  }
};

void bench_sgemm_batched(benchmark::State& state, Impl impl, Case cs, int64_t batch, int threads) {
  set_threads(impl, threads);
  if (impl == Impl::eigen) Eigen::setNbThreads(1);
  if (impl == Impl::openblas) set_threads(Impl::vigt, threads);  // OpenBLAS single-threaded inside omp
  Buffers buf(size_t(batch * cs.m * cs.k), size_t(batch * cs.k * cs.n), size_t(batch * cs.m * cs.n));
  BatchedRunner runner(impl, cs, batch, threads, buf.a.data(), buf.b.data(), buf.c.data());
  runner.run(buf.a.data(), buf.b.data(), buf.c.data());
  const double t0 = omp_get_wtime();
  for (auto _ : state) {
    runner.run(buf.a.data(), buf.b.data(), buf.c.data());
    benchmark::ClobberMemory();
  }
  const double wall = omp_get_wtime() - t0;
  set_counters(state, 2.0 * double(batch) * double(cs.m) * double(cs.n) * double(cs.k), threads, wall);
}

std::string case_name(const char* impl, const char* op, const Case& cs, int threads, int64_t batch = 0) {
  std::string name = std::string(impl) + "/" + op + "/" + (cs.tn ? "T" : "N") + (cs.nt ? "T" : "N") + "/";
  if (batch > 0) name += std::to_string(batch) + "x";
  name += std::to_string(cs.m) + "x" + std::to_string(cs.n) + "x" + std::to_string(cs.k);
  return name + "/threads:" + std::to_string(threads);
}

bool available(Impl impl) {
#if !VIGT_HAVE_DNNL
  if (impl == Impl::onednn) return false;
#endif
#if !VIGT_HAVE_OPENBLAS
  if (impl == Impl::openblas) return false;
#endif
  return true;
}

void register_all() {
  for (int t : {1, 2}) {
    benchmark::RegisterBenchmark(("peak/fma/threads:" + std::to_string(t)).c_str(),
                                 [t](benchmark::State& s) { bench_peak(s, t); })
        ->Unit(benchmark::kMillisecond);
  }
  const Impl impls[] = {Impl::vigt, Impl::onednn, Impl::openblas, Impl::eigen};
  const Case big[] = {{1024, 1024, 1024, false}, {2048, 2048, 2048, false}, {2304, 768, 768, false},
                      {2304, 3072, 768, false},  {1024, 1024, 4096, false}};
  // The ViT block's linears (bench_vit_block: 6 x 216 tokens, E 384): forward x W^T is NT, the backward's
  // dX = g W is NN; K = 384 or 1536, so one or two KC blocks. The weight gradient dW = g^T x is TN with
  // K = the 1296 tokens.
  const Case vit[] = {{1296, 1152, 384, true},       {1296, 1536, 384, true},       {1296, 384, 1536, true},
                      {1296, 384, 1152, false},      {1296, 1536, 384, false},      {1152, 384, 1296, false, true},
                      {1536, 384, 1296, false, true}, {384, 1536, 1296, false, true}, {384, 384, 1296, false, true}};
  for (const Case& cs : vit)
    for (int t : {1, 2})
      for (Impl impl : impls) {
        if (!available(impl)) continue;
        benchmark::RegisterBenchmark(case_name(impl_name(impl), "sgemm", cs, t).c_str(),
                                     [=](benchmark::State& s) { bench_sgemm(s, impl, cs, t); })
            ->Unit(benchmark::kMillisecond);
      }
  // The model's small and skinny products (no-pack path): per-head attention and the decoder MLP.
  // The last: the tiny decoder's weight gradient g^T x over 8192 points (TN, 3 output tiles).
  const Case small[] = {{216, 216, 64, true}, {216, 64, 216, false}, {65536, 64, 64, false}, {65536, 16, 64, false},
                        {32, 32, 8192, false, true}};
  for (const Case& base : big)
    for (bool nt : {false, true})
      for (int t : {1, 2})
        for (Impl impl : impls) {
          if (!available(impl)) continue;
          const Case cs{base.m, base.n, base.k, nt};
          benchmark::RegisterBenchmark(case_name(impl_name(impl), "sgemm", cs, t).c_str(),
                                       [=](benchmark::State& s) { bench_sgemm(s, impl, cs, t); })
                    ->Unit(benchmark::kMillisecond);
        }
  for (const Case& cs : small)
    for (int t : {1, 2})
      for (Impl impl : impls) {
        if (!available(impl)) continue;
        benchmark::RegisterBenchmark(case_name(impl_name(impl), "sgemm", cs, t).c_str(),
                                     [=](benchmark::State& s) { bench_sgemm(s, impl, cs, t); })
                ->Unit(benchmark::kMicrosecond);
      }
  for (bool nt : {false, true})
    for (int t : {1, 2})
      for (Impl impl : impls) {
        if (!available(impl)) continue;
        const Case cs{64, 64, 64, nt};
        benchmark::RegisterBenchmark(case_name(impl_name(impl), "sgemm_batched", cs, t, 96).c_str(),
                                     [=](benchmark::State& s) { bench_sgemm_batched(s, impl, cs, 96, t); })
                ->Unit(benchmark::kMicrosecond);
      }
  // The teaching ladder (blislab step0..3) at sizes the naive loop can finish.
  for (int64_t d : {256, 512})
    for (Impl impl : {Impl::vigt_naive, Impl::vigt_blocked, Impl::vigt_packed, Impl::vigt_simd, Impl::vigt})
      for (int t : {1, 2}) {
        if ((impl == Impl::vigt_naive || impl == Impl::vigt_blocked) && t > 1) continue;  // single-threaded
        const Case cs{d, d, d, false};
        benchmark::RegisterBenchmark(case_name(impl_name(impl), "sgemm", cs, t).c_str(),
                                     [=](benchmark::State& s) { bench_sgemm(s, impl, cs, t); })
                ->Unit(benchmark::kMillisecond);
      }
}

}  // namespace

int main(int argc, char** argv) {
  return vigt::bench::run_benchmarks(argc, argv, "bench_gemm", register_all, {
#if !VIGT_HAVE_DNNL
    "oneDNN was not found at configure time (libdnnl-dev); onednn/* skipped",
#endif
#if !VIGT_HAVE_OPENBLAS
    "OpenBLAS was not found at configure time (libopenblas-dev); openblas/* skipped",
#endif
  });
}

// The memory-bound kernels the paper forward spends its non-GEMM time in (session 13's kernel table,
// bench/NOTES.md): the decoder's concat halves, NCHW <-> channels-last copies (with and without the
// bf16 cast of autocast), a contiguous copy, and the DPT's bilinear upsampling forward and backward.
// Each case reports GB/s of the bytes it must move (every input read once, every output written
// once), and the same run's cudaMemcpy device-to-device of the same byte count is the ceiling
// (memcpy/... cases): on an H100 SXM ~3 TB/s of HBM3 at most.
#include <benchmark/benchmark.h>

#include <string>

#include "cuda_timing.h"
#include "kernels/cuda/resize.h"
#include "tensor/random.h"
#include "tensor/tensor.h"
#include "tensor/view.h"

namespace {

using namespace vigt;

constexpr int kWarmup = 3;

void set_bytes(benchmark::State& state, double bytes) {
  state.counters["GB/s"] = benchmark::Counter(bytes * double(state.iterations()), benchmark::Counter::kIsRate);
  state.counters["MB"] = bytes / 1e6;
}

Tensor random_on_gpu(const Shape& shape) {
  Generator gen(1);
  return to_device(uniform(shape, -1, 1, DType::f32, gen), Device::cuda);
}

// The ceiling: one cudaMemcpyAsync of `bytes` (read + write, counted as 2 x bytes moved).
void memcpy_d2d(benchmark::State& state, int64_t bytes) {
  if (!bench::gpu_ready(state)) return;
  Tensor a = empty({bytes / 4}, DType::f32, Device::cuda), b = empty({bytes / 4}, DType::f32, Device::cuda);
  bench::time_cuda(state, kWarmup, [&] { VIGT_CUDA_CHECK(cudaMemcpyAsync(b.raw_data(), a.raw_data(), size_t(bytes), cudaMemcpyDeviceToDevice)); });
  set_bytes(state, 2.0 * double(bytes));
}

// [rows, c] into one half of [rows, 2c] (the decoder's feature concat).
void concat_half(benchmark::State& state, int64_t rows, int64_t c) {
  if (!bench::gpu_ready(state)) return;
  const Tensor src = random_on_gpu({rows, c});
  Tensor dst = empty({rows, 2 * c}, DType::f32, Device::cuda);
  bench::time_cuda(state, kWarmup, [&] { copy_into(view::narrow(dst, 1, c, c), src); });
  set_bytes(state, 2.0 * double(src.numel()) * 4);
}

void contiguous(benchmark::State& state, int64_t n) {
  if (!bench::gpu_ready(state)) return;
  const Tensor src = random_on_gpu({n});
  Tensor dst = empty({n}, DType::f32, Device::cuda);
  bench::time_cuda(state, kWarmup, [&] { copy_into(dst, src); });
  set_bytes(state, 2.0 * double(n) * 4);
}

// x [N, C, H, W] contiguous -> channels-last (a contiguous [N, H, W, C] seen as NCHW), or back; to_bf16:
// the destination bf16 (autocast's operand cast).
void to_channels_last(benchmark::State& state, const Shape& s, bool back, bool to_bf16) {
  if (!bench::gpu_ready(state)) return;
  const DType dt = to_bf16 ? DType::bf16 : DType::f32;
  const Tensor src = back ? view::permute(random_on_gpu({s[0], s[2], s[3], s[1]}), {0, 3, 1, 2}) : random_on_gpu(s);
  Tensor dst = back ? empty(s, dt, Device::cuda) : view::permute(empty({s[0], s[2], s[3], s[1]}, dt, Device::cuda), {0, 3, 1, 2});
  bench::time_cuda(state, kWarmup, [&] { copy_into(dst, src); });
  set_bytes(state, double(src.numel()) * (4.0 + (to_bf16 ? 2.0 : 4.0)));
}

// Bilinear [N, C, h, w] -> [N, C, H, W] (align_corners false), forward or its backward.
void bilinear(benchmark::State& state, const Shape& s, int64_t out_h, int64_t out_w, bool backward) {
  if (!bench::gpu_ready(state)) return;
  const cuda::ResizeAxis ah{s[2], out_h, false, std::nullopt}, aw{s[3], out_w, false, std::nullopt};
  const Tensor small = random_on_gpu(s), large = random_on_gpu({s[0], s[1], out_h, out_w});
  Tensor small_out = empty(s, DType::f32, Device::cuda), large_out = empty({s[0], s[1], out_h, out_w}, DType::f32, Device::cuda);
  bench::time_cuda(state, kWarmup, [&] {
    if (backward) {
      cuda::resize_backward(cuda::ResizeMode::bilinear, large, ah, aw, small_out);
    } else {
      cuda::resize_forward(cuda::ResizeMode::bilinear, small, ah, aw, large_out);
    }
  });
  set_bytes(state, double(small.numel() + large.numel()) * 4.0);
}

void register_all() {
  auto reg = [](const std::string& name, auto fn) {
    benchmark::RegisterBenchmark(name.c_str(), fn)->UseManualTime()->Unit(benchmark::kMicrosecond)->MinTime(0.2);
  };
  reg("memcpy/d2d/307MB", [](benchmark::State& s) { memcpy_d2d(s, int64_t(300000) * 256 * 4); });
  reg("copy/concat_half/300000x256_of_512", [](benchmark::State& s) { concat_half(s, 300000, 256); });
  reg("copy/contiguous/76.8M", [](benchmark::State& s) { contiguous(s, int64_t(300000) * 256); });
  reg("copy/to_channels_last/6x256x128x128", [](benchmark::State& s) { to_channels_last(s, {6, 256, 128, 128}, false, false); });
  reg("copy/from_channels_last/6x256x128x128", [](benchmark::State& s) { to_channels_last(s, {6, 256, 128, 128}, true, false); });
  reg("cast_bf16/to_channels_last/6x256x128x128", [](benchmark::State& s) { to_channels_last(s, {6, 256, 128, 128}, false, true); });
  reg("resize/bilinear/6x256x64x64_to_512x512", [](benchmark::State& s) { bilinear(s, {6, 256, 64, 64}, 512, 512, false); });
  reg("resize/bilinear_backward/6x256x64x64_to_512x512", [](benchmark::State& s) { bilinear(s, {6, 256, 64, 64}, 512, 512, true); });
  reg("resize/bilinear/6x256x64x64_to_128x128", [](benchmark::State& s) { bilinear(s, {6, 256, 64, 64}, 128, 128, false); });
}

}  // namespace

int main(int argc, char** argv) {
  register_all();
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();
}

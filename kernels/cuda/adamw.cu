// Multi-tensor AdamW; the update rule and its PyTorch operation order: kernels/cpu/adamw.h,
// docs/derivations/adamw.md.
#include <cmath>

#include "kernels/cuda/adamw.h"
#include "kernels/cuda/launch.cuh"

namespace vigt::cuda {

namespace {

constexpr int64_t kChunk = 4096;  // elements per block

struct TensorEntry {
  float* p;
  const float* g;
  float* m;
  float* v;
  int64_t n;
  float decay;  // 1 - lr * wd, rounded to float
};

struct ChunkEntry {
  int32_t tensor;
  int64_t start;
};

struct Scalars {
  float b1, one_minus_b1, b2, one_minus_b2, neg_step_size, bc2_sqrt, eps;
};

// tensors: the table of parameters (pointers to p, g, m, v, their length, their decay factor);
// chunks: one (tensor, start) per block, kChunk elements each; s: the step's float scalars.
__global__ void adamw_kernel(const TensorEntry* tensors, const ChunkEntry* chunks, Scalars s) {
  const ChunkEntry c = chunks[blockIdx.x];
  const TensorEntry t = tensors[c.tensor];
  const int64_t end = min(t.n, c.start + kChunk);
  for (int64_t i = c.start + threadIdx.x; i < end; i += blockDim.x) {
    const float gi = t.g[i];
    float pi = __fmul_rn(t.p[i], t.decay);
    float mi = __fmul_rn(t.m[i], s.b1);
    mi = __fadd_rn(mi, __fmul_rn(s.one_minus_b1, gi));
    float vi = __fmul_rn(t.v[i], s.b2);
    vi = __fadd_rn(vi, __fmul_rn(__fmul_rn(s.one_minus_b2, gi), gi));
    const float denom = __fadd_rn(__fdiv_rn(__fsqrt_rn(vi), s.bc2_sqrt), s.eps);
    pi = __fadd_rn(pi, __fdiv_rn(__fmul_rn(s.neg_step_size, mi), denom));
    t.p[i] = pi;
    t.m[i] = mi;
    t.v[i] = vi;
  }
}

}  // namespace

void adamw_update_multi(const AdamWStep& s, const std::vector<AdamWTensors>& tensors) {
  if (s.step < 1) throw std::invalid_argument("kernels/cuda/adamw.cu: step counts from 1");
  std::vector<TensorEntry> entries;
  std::vector<ChunkEntry> chunks;
  for (const AdamWTensors& e : tensors) {
    for (const Tensor* t : {&e.param, &e.grad, &e.exp_avg, &e.exp_avg_sq})
      if (t->device() != Device::cuda || t->dtype() != DType::f32 || !t->is_contiguous() || t->shape() != e.param.shape())
        throw std::invalid_argument("kernels/cuda/adamw.cu: every tensor must be a contiguous cuda f32 tensor of shape " + shape_str(e.param.shape()));
    const int64_t n = e.param.numel();
    if (n == 0) continue;
    const int32_t id = int32_t(entries.size());
    entries.push_back({e.param.data<float>(), e.grad.data<float>(), e.exp_avg.data<float>(), e.exp_avg_sq.data<float>(), n,
                       float(1.0 - s.lr * e.weight_decay)});
    for (int64_t start = 0; start < n; start += kChunk) chunks.push_back({id, start});
  }
  if (!chunks.empty()) {
    const double bias_correction1 = 1.0 - std::pow(s.beta1, double(s.step));
    const double bias_correction2 = 1.0 - std::pow(s.beta2, double(s.step));
    const Scalars sc{float(s.beta1), float(1.0 - s.beta1), float(s.beta2), float(1.0 - s.beta2), float(-(s.lr / bias_correction1)),
                     float(std::sqrt(bias_correction2)), float(s.eps)};
    // The tables travel in one device buffer from the caching pool (freed after the kernel is
    // queued: the pool hands the block out again only to work queued later on the same stream).
    const size_t tensor_bytes = entries.size() * sizeof(TensorEntry), chunk_bytes = chunks.size() * sizeof(ChunkEntry);
    const size_t chunk_offset = (tensor_bytes + 15) / 16 * 16;
    Tensor table = empty({int64_t(chunk_offset + chunk_bytes)}, DType::u8, Device::cuda);
    char* base = static_cast<char*>(table.raw_data());
    VIGT_CUDA_CHECK(cudaMemcpy(base, entries.data(), tensor_bytes, cudaMemcpyHostToDevice));
    VIGT_CUDA_CHECK(cudaMemcpy(base + chunk_offset, chunks.data(), chunk_bytes, cudaMemcpyHostToDevice));
    if (chunks.size() > size_t(INT32_MAX)) throw std::invalid_argument("kernels/cuda/adamw.cu: too many chunks");
    adamw_kernel<<<unsigned(chunks.size()), 256>>>(reinterpret_cast<const TensorEntry*>(base), reinterpret_cast<const ChunkEntry*>(base + chunk_offset), sc);
    detail::check_launch("adamw_kernel");
  }
  for (const AdamWTensors& e : tensors) {
    e.param.bump_version();
    e.exp_avg.bump_version();
    e.exp_avg_sq.bump_version();
  }
}

void adamw_update(const AdamWStep& s, const Tensor& param, const Tensor& grad, const Tensor& exp_avg, const Tensor& exp_avg_sq) {
  adamw_update_multi(s, {AdamWTensors{param, grad, exp_avg, exp_avg_sq, s.weight_decay}});
}

}  // namespace vigt::cuda

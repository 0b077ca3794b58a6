// The fused ResNet-FC stack's driver: operand checks, the row-block loops over OpenMP threads, the
// weight-gradient groups and their reduction (formulas and the determinism argument in
// residual_fc_stack.h; the per-block algorithm in residual_fc_stack_internal.h).
#include "kernels/cpu/residual_fc_stack.h"

#include <omp.h>

#include <algorithm>
#include <string>
#include <type_traits>
#include <vector>

#include "kernels/cpu/cpu_features.h"
#include "kernels/cpu/residual_fc_stack_internal.h"

namespace vigt::cpu {

namespace {

using namespace residual_fc_stack_detail;

[[noreturn]] void fail(const std::string& what) { throw std::invalid_argument("kernels/cpu/residual_fc_stack.cpp: " + what); }

template <typename T>
struct PortableProduct {
  static void run(int64_t P, int64_t J, int64_t W, const T* a, int64_t sp, int64_t sj, const T* b, const T* bias,
                  bool accumulate, T* c) {
    for (int64_t p = 0; p < P; ++p) {
      T* cr = c + p * W;
      if (!accumulate)
        for (int64_t w = 0; w < W; ++w) cr[w] = bias ? bias[w] : T(0);
      for (int64_t j = 0; j < J; ++j) {
        const T s = a[p * sp + j * sj];
        const T* br = b + j * W;
        for (int64_t w = 0; w < W; ++w) cr[w] += s * br[w];
      }
    }
  }
};

void check(const Tensor& t, const Shape& shape, DType dtype, const char* what, bool optional = false) {
  if (!t.defined()) {
    if (optional) return;
    fail(std::string(what) + " is missing");
  }
  if (t.shape() != shape) fail(std::string(what) + " has shape " + shape_str(t.shape()) + ", expected " + shape_str(shape));
  if (t.dtype() != dtype) fail(std::string(what) + " is " + dtype_name(t.dtype()) + ", expected " + dtype_name(dtype));
  if (!t.is_contiguous()) fail(std::string(what) + " must be contiguous");
}

Shape with_last(const Tensor& x0, int64_t last) {  // x0's leading dims, then `last`
  Shape s = x0.shape();
  s.back() = last;
  return s;
}

template <typename T>
Operands<T> operands(const Tensor& x0, const Tensor& adds, const Tensor& w1, const Tensor& b1, const Tensor& w2,
                     const Tensor& b2, const Tensor& head_w, const Tensor& head_b, bool relu_head) {
  const ResidualFcStackDims d = residual_fc_stack_dims(x0, adds, w1, b1, w2, b2, head_w, head_b);
  for (const Tensor* t : {&x0, &adds, &w1, &b1, &w2, &b2, &head_w, &head_b})
    if (t->defined() && t->device() != Device::cpu) fail("an operand is not a CPU tensor");
  Operands<T> o;
  o.rows = d.rows;
  o.width = d.width;
  o.blocks = d.blocks;
  o.outputs = d.outputs;
  o.relu_head = relu_head;
  o.x0 = x0.data<T>();
  o.adds = adds.defined() ? adds.data<T>() : nullptr;
  o.w1 = w1.data<T>();
  o.b1 = b1.data<T>();
  o.w2 = w2.data<T>();
  o.b2 = b2.data<T>();
  o.head_w = head_w.data<T>();
  o.head_b = head_b.defined() ? head_b.data<T>() : nullptr;
  return o;
}

// The forward's B operands: wt[k][j][o] = w[kW + o][j], made once per call (K*W*W elements each).
template <typename T>
Tensor transposed_blocks(const T* w, int64_t K, int64_t W, DType dtype) {
  Tensor t = empty({K, W, W}, dtype);
  T* d = t.data<T>();
  for (int64_t k = 0; k < K; ++k)
    for (int64_t o = 0; o < W; ++o)
      for (int64_t j = 0; j < W; ++j) d[(k * W + j) * W + o] = w[(k * W + o) * W + j];
  return t;
}

template <typename T>
bool use_avx512(const Operands<T>& o) {
  if constexpr (std::is_same_v<T, float>) return active_isa() == Isa::avx512 && residual_fc_stack_detail::avx512_supports_width(o.width);
  return false;
}

int threads_for(int64_t items) { return int(std::max<int64_t>(1, std::min<int64_t>(items, omp_get_max_threads()))); }

template <typename T>
void forward_typed(Operands<T> o, T* y) {
  const Tensor w1t = transposed_blocks(o.w1, o.blocks, o.width, dtype_of<T>::value);
  const Tensor w2t = transposed_blocks(o.w2, o.blocks, o.width, dtype_of<T>::value);
  o.w1t = w1t.data<T>();
  o.w2t = w2t.data<T>();
  const int64_t nblocks = (o.rows + kBlockRows - 1) / kBlockRows;
  const int threads = omp_in_parallel() ? 1 : threads_for(nblocks);
  const int64_t per_thread = forward_scratch(o.width);
  Tensor scratch = empty({threads, per_thread}, dtype_of<T>::value);
  const bool simd = use_avx512(o);
#pragma omp parallel num_threads(threads)
  {
    T* s = scratch.data<T>() + omp_get_thread_num() * per_thread;
#pragma omp for schedule(static)
    for (int64_t b = 0; b < nblocks; ++b) {
      const int64_t r0 = b * kBlockRows, n = std::min(kBlockRows, o.rows - r0);
      if constexpr (std::is_same_v<T, float>)
        if (simd) { forward_rows_avx512(o, r0, n, s, y); continue; }
      RowBlock<T, PortableProduct<T>>::forward(o, r0, n, s, y);
    }
  }
}

template <typename T>
void backward_typed(Operands<T> o, const T* gy, T* g_x0, T* g_adds, T* const weight_grads[6]) {
  const int64_t W = o.width, K = o.blocks, O = o.outputs;
  const Tensor w1t = transposed_blocks(o.w1, K, W, dtype_of<T>::value);
  const Tensor w2t = transposed_blocks(o.w2, K, W, dtype_of<T>::value);
  o.w1t = w1t.data<T>();
  o.w2t = w2t.data<T>();
  // Groups: a function of M alone (residual_fc_stack.h), each a whole number of row blocks.
  const int64_t nblocks = (o.rows + kBlockRows - 1) / kBlockRows;
  const int64_t wanted = std::max<int64_t>(1, std::min(kMaxGroups, (o.rows + kGroupRows - 1) / kGroupRows));
  const int64_t blocks_per_group = std::max<int64_t>(1, (nblocks + wanted - 1) / wanted);
  const int64_t groups = std::max<int64_t>(1, (nblocks + blocks_per_group - 1) / blocks_per_group);
  const int64_t P = partial_size(W, K, O);
  Tensor partials = zeros({groups, P}, dtype_of<T>::value);
  const int threads = omp_in_parallel() ? 1 : threads_for(groups);
  const int64_t per_thread = backward_scratch(W, K);
  Tensor scratch = empty({threads, per_thread}, dtype_of<T>::value);
  const bool simd = use_avx512(o);
#pragma omp parallel num_threads(threads)
  {
    T* s = scratch.data<T>() + omp_get_thread_num() * per_thread;
#pragma omp for schedule(dynamic, 1)
    for (int64_t g = 0; g < groups; ++g) {
      T* partial = partials.data<T>() + g * P;
      for (int64_t b = g * blocks_per_group; b < std::min(nblocks, (g + 1) * blocks_per_group); ++b) {
        const int64_t r0 = b * kBlockRows, n = std::min(kBlockRows, o.rows - r0);
        if constexpr (std::is_same_v<T, float>)
          if (simd) { backward_rows_avx512(o, gy, r0, n, s, g_x0, g_adds, partial); continue; }
        RowBlock<T, PortableProduct<T>>::backward(o, gy, r0, n, s, g_x0, g_adds, partial);
      }
    }
  }
  // The partials in group order, in double (group-major so the reads stream: the same additions per
  // element, in the same order, as a per-element loop over groups): [dW1][db1][dW2][db2][dWh][dbh].
  std::vector<double> total(size_t(P), 0.0);
  const T* part = partials.data<T>();
  for (int64_t g = 0; g < groups; ++g)
    for (int64_t e = 0; e < P; ++e) total[size_t(e)] += double(part[g * P + e]);
  const int64_t sizes[6] = {K * W * W, K * W, K * W * W, K * W, O * W, O};
  int64_t offset = 0;
  for (int i = 0; i < 6; ++i) {
    if (T* out = weight_grads[i])
      for (int64_t e = 0; e < sizes[i]; ++e) out[e] = T(total[size_t(offset + e)]);
    offset += sizes[i];
  }
}

template <typename T>
T* ptr(const Tensor& t) { return t.defined() ? t.data<T>() : nullptr; }

}  // namespace

ResidualFcStackDims residual_fc_stack_dims(const Tensor& x0, const Tensor& adds, const Tensor& w1, const Tensor& b1,
                                           const Tensor& w2, const Tensor& b2, const Tensor& head_w, const Tensor& head_b) {
  if (!x0.defined() || (x0.dtype() != DType::f32 && x0.dtype() != DType::f64)) fail("x0 must be an f32 or f64 tensor");
  if (!w1.defined() || w1.dim() != 2 || !head_w.defined() || head_w.dim() != 2) fail("w1 [K*W, W] and head_w [O, W] are required");
  ResidualFcStackDims d;
  d.width = w1.shape()[1];
  d.blocks = d.width > 0 ? w1.shape()[0] / d.width : 0;
  d.outputs = head_w.shape()[0];
  if (d.width <= 0 || d.blocks <= 0 || d.blocks * d.width != w1.shape()[0])
    fail("w1 " + shape_str(w1.shape()) + " is not [K*W, W] with K >= 1");
  const DType dt = x0.dtype();
  const int64_t W = d.width, KW = d.blocks * W;
  if (x0.dim() < 1 || x0.shape().back() != W) fail("x0 " + shape_str(x0.shape()) + " must end in the width " + std::to_string(W));
  check(x0, x0.shape(), dt, "x0");
  d.rows = x0.numel() / W;
  check(adds, with_last(x0, KW), dt, "adds", true);
  check(w1, {KW, W}, dt, "w1");
  check(b1, {KW}, dt, "b1");
  check(w2, {KW, W}, dt, "w2");
  check(b2, {KW}, dt, "b2");
  check(head_w, {d.outputs, W}, dt, "head_w");
  check(head_b, {d.outputs}, dt, "head_b", true);
  return d;
}

void residual_fc_stack_check_output(const Tensor& x0, const ResidualFcStackDims& d, const Tensor& y, const char* what) {
  check(y, with_last(x0, d.outputs), x0.dtype(), what);
}

void residual_fc_stack_check_grads(const Tensor& x0, const Tensor& adds, const Tensor& w1, const Tensor& b1, const Tensor& w2,
                                   const Tensor& b2, const Tensor& head_w, const ResidualFcStackDims& d, const Tensor& g_x0,
                                   const Tensor& g_adds, const Tensor& g_w1, const Tensor& g_b1, const Tensor& g_w2,
                                   const Tensor& g_b2, const Tensor& g_head_w, const Tensor& g_head_b) {
  const DType dt = x0.dtype();
  check(g_x0, x0.shape(), dt, "g_x0", true);
  if (g_adds.defined() && !adds.defined()) fail("g_adds given without adds");
  if (adds.defined()) check(g_adds, adds.shape(), dt, "g_adds", true);
  check(g_w1, w1.shape(), dt, "g_w1", true);
  check(g_b1, b1.shape(), dt, "g_b1", true);
  check(g_w2, w2.shape(), dt, "g_w2", true);
  check(g_b2, b2.shape(), dt, "g_b2", true);
  check(g_head_w, head_w.shape(), dt, "g_head_w", true);
  check(g_head_b, {d.outputs}, dt, "g_head_b", true);
}

void residual_fc_stack_forward(const Tensor& x0, const Tensor& adds, const Tensor& w1, const Tensor& b1,
                               const Tensor& w2, const Tensor& b2, const Tensor& head_w, const Tensor& head_b,
                               bool relu_head, const Tensor& y) {
  auto run = [&](auto tag) {
    using T = decltype(tag);
    const auto o = operands<T>(x0, adds, w1, b1, w2, b2, head_w, head_b, relu_head);
    residual_fc_stack_check_output(x0, {o.rows, o.width, o.blocks, o.outputs}, y, "y");
    forward_typed(o, y.data<T>());
  };
  if (x0.defined() && x0.dtype() == DType::f64) run(double{});
  else run(float{});
}

void residual_fc_stack_backward(const Tensor& gy, const Tensor& x0, const Tensor& adds, const Tensor& w1,
                                const Tensor& b1, const Tensor& w2, const Tensor& b2, const Tensor& head_w,
                                const Tensor& head_b, bool relu_head, const Tensor& g_x0, const Tensor& g_adds,
                                const Tensor& g_w1, const Tensor& g_b1, const Tensor& g_w2, const Tensor& g_b2,
                                const Tensor& g_head_w, const Tensor& g_head_b) {
  auto run = [&](auto tag) {
    using T = decltype(tag);
    const auto o = operands<T>(x0, adds, w1, b1, w2, b2, head_w, head_b, relu_head);
    const ResidualFcStackDims d{o.rows, o.width, o.blocks, o.outputs};
    residual_fc_stack_check_output(x0, d, gy, "gy");
    residual_fc_stack_check_grads(x0, adds, w1, b1, w2, b2, head_w, d, g_x0, g_adds, g_w1, g_b1, g_w2, g_b2, g_head_w, g_head_b);
    T* const weight_grads[6] = {ptr<T>(g_w1), ptr<T>(g_b1), ptr<T>(g_w2), ptr<T>(g_b2), ptr<T>(g_head_w), ptr<T>(g_head_b)};
    backward_typed(o, gy.data<T>(), ptr<T>(g_x0), ptr<T>(g_adds), weight_grads);
  };
  if (x0.defined() && x0.dtype() == DType::f64) run(double{});
  else run(float{});
}

}  // namespace vigt::cpu

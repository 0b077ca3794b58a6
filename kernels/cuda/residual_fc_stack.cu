// The fused ResNet-FC stack on the GPU (formulas: kernels/cpu/residual_fc_stack.h; derivation:
// docs/derivations/residual_fc_stack.md).
//
// Thread layout: one thread owns one row (one query point) and keeps its W-wide activations in
// registers; the weights are read with warp-uniform addresses (one L1 transaction serves the warp).
// At W = 32 a row's whole stack is ~10 K multiply-adds on ~0.9 KB of input: the separate ops spent
// their time moving [M, 32] activations through HBM and in 128 x 128 GEMM tiles three-quarters empty.
//
// Backward, per tile of TR rows (one CTA, TR = blockDim.x threads, a thread a row):
//   forward to the head; dh = dy Wh; then for block k = K-1 .. 0 the thread recomputes its row's
//   r_k, a_k from x0 (blocks 0..k: K(K+1)/2 block forwards in all, cheaper in registers than holding
//   2 K W values a row) and runs the chain rule back. The weight gradients are sums over rows: the
//   tile's rows put their two factors (d and a, then du and r, then dy and h) into shared memory, and
//   the CTA's threads each own fixed entries of the W x W product, summed over the tile's rows in row
//   order and added to the CTA's own partial in global memory. A CTA walks the tiles blockIdx.x,
//   blockIdx.x + gridDim.x, ...; gridDim.x = min(tiles, kMaxCtas) depends on M only; a last kernel
//   adds the CTAs' partials in CTA order (in double): the same bits on every run, no atomics.
#include <algorithm>
#include <type_traits>

#include "kernels/cpu/residual_fc_stack.h"
#include "kernels/cuda/launch.cuh"
#include "kernels/cuda/residual_fc_stack.h"

namespace vigt::cuda {

namespace {

constexpr int kMaxOutputs = 8;   // head width O (the decoder's heads are 1 and 2 wide)
constexpr int kMaxWidth = 64;    // W
constexpr int kMaxCtas = 256;    // weight-gradient partials (256 x 42 KB at K = 5, W = 32, f32)

[[noreturn]] void fail(const std::string& what) { throw std::invalid_argument("kernels/cuda/residual_fc_stack.cu: " + what); }

template <typename T>
struct Stack {  // device pointers, row-major contiguous (kernels/cpu/residual_fc_stack.h)
  int64_t rows;
  int W, K, O;
  bool relu_head;
  const T *x0, *adds, *w1, *b1, *w2, *b2, *wh, *bh;  // adds, bh may be null
};

template <typename T>
__device__ __forceinline__ T relu(T v) { return v > T(0) ? v : T(0); }

// One thread, one row: r = relu(net + adds_k); a = relu(W1_k r + b1_k); net = r + W2_k a + b2_k.
// WM: the register arrays' size; W = WM when EXACT (the compiler then knows every weight offset).
template <typename T, int WM, bool EXACT>
__device__ __forceinline__ void block_forward(const Stack<T>& s, int k, int64_t row, T (&net)[WM], T (&r)[WM], T (&a)[WM]) {
  const int W = EXACT ? WM : s.W;
  const T* add = s.adds ? s.adds + row * int64_t(s.K) * W + int64_t(k) * W : nullptr;
#pragma unroll(EXACT ? WM : 1)
  for (int j = 0; j < WM; ++j)
    if (j < W) r[j] = relu(net[j] + (add ? add[j] : T(0)));
  const T* w1 = s.w1 + int64_t(k) * W * W;
  const T* b1 = s.b1 + k * W;
#pragma unroll(EXACT ? WM : 1)
  for (int o = 0; o < WM; ++o)
    if (o < W) {
      T u = b1[o];
#pragma unroll(EXACT ? WM : 1)
      for (int j = 0; j < WM; ++j)
        if (j < W) u += w1[o * W + j] * r[j];
      a[o] = relu(u);
    }
  const T* w2 = s.w2 + int64_t(k) * W * W;
  const T* b2 = s.b2 + k * W;
#pragma unroll(EXACT ? WM : 1)
  for (int o = 0; o < WM; ++o)
    if (o < W) {
      T v = b2[o];
#pragma unroll(EXACT ? WM : 1)
      for (int j = 0; j < WM; ++j)
        if (j < W) v += w2[o * W + j] * a[j];
      net[o] = r[o] + v;
    }
}

template <typename T, int WM, bool EXACT>
__device__ __forceinline__ void load_row(const Stack<T>& s, int64_t row, T (&net)[WM]) {
  const int W = EXACT ? WM : s.W;
#pragma unroll(EXACT ? WM : 1)
  for (int j = 0; j < WM; ++j)
    if (j < W) net[j] = s.x0[row * W + j];
}

// The backward's two products, one thread one row: out[i] = ((init ? init[i] : 0) + sum_o w[o W + i] v[o])
// * [act[i] > 0], i.e. (init + W^T v) masked by the forward activation act (= relu(pre), so act > 0 iff
// pre > 0). w: one block's [W, W] weight (out x in).
template <typename T, int WM, bool EXACT>
__device__ __forceinline__ void masked_transposed_product(const Stack<T>& s, const T* w, const T (&v)[WM], const T* init,
                                                          const T (&act)[WM], T (&out)[WM]) {
  const int W = EXACT ? WM : s.W;
#pragma unroll(EXACT ? WM : 1)
  for (int i = 0; i < WM; ++i)
    if (i < W) {
      T acc = init ? init[i] : T(0);
#pragma unroll(EXACT ? WM : 1)
      for (int o = 0; o < WM; ++o)
        if (o < W) acc += w[o * W + i] * v[o];
      out[i] = act[i] > T(0) ? acc : T(0);
    }
}

// Row t of the two [TR, ld] stages: X[t] = x[0:W], Y[t] = y[0:W].
template <typename T, int WM, bool EXACT>
__device__ __forceinline__ void stage_row(const Stack<T>& s, T* X, T* Y, int ld, const T (&x)[WM], const T (&y)[WM]) {
  const int W = EXACT ? WM : s.W;
  const int t = threadIdx.x;
#pragma unroll(EXACT ? WM : 1)
  for (int j = 0; j < WM; ++j)
    if (j < W) {
      X[t * ld + j] = x[j];
      Y[t * ld + j] = y[j];
    }
}

// y [M, O]: a grid-stride loop over rows, a thread a row.
template <typename T, int WM, bool EXACT>
__global__ void __launch_bounds__(128) forward_kernel(Stack<T> s, T* y) {
  const int W = EXACT ? WM : s.W;
  for (int64_t row = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; row < s.rows; row += int64_t(gridDim.x) * blockDim.x) {
    T net[WM], r[WM], a[WM];
    load_row<T, WM, EXACT>(s, row, net);
    for (int k = 0; k < s.K; ++k) block_forward<T, WM, EXACT>(s, k, row, net, r, a);
    for (int q = 0; q < s.O; ++q) {
      T v = s.bh ? s.bh[q] : T(0);
#pragma unroll(EXACT ? WM : 1)
      for (int j = 0; j < WM; ++j)
        if (j < W) v += s.wh[q * W + j] * (s.relu_head ? relu(net[j]) : net[j]);
      y[row * s.O + q] = v;
    }
  }
}

// out_w[o * W + i] += sum over the tile's rows of X[r][o] Y[r][i] (o < P, i < W) and out_b[o] +=
// sum_r X[r][o] (out_b may be null): every thread owns fixed entries, rows summed in order.
template <typename T>
__device__ void add_tile_products(T* out_w, T* out_b, const T* X, const T* Y, int P, int W, int ld) {
  const int rows = blockDim.x;
  for (int e = threadIdx.x; e < P * W; e += blockDim.x) {
    const int o = e / W, i = e - o * W;
    T acc = T(0);
    for (int r = 0; r < rows; ++r) acc += X[r * ld + o] * Y[r * ld + i];
    out_w[e] += acc;
  }
  if (out_b)
    for (int o = threadIdx.x; o < P; o += blockDim.x) {
      T acc = T(0);
      for (int r = 0; r < rows; ++r) acc += X[r * ld + o];
      out_b[o] += acc;
    }
}

// partials [gridDim.x, P]: this CTA's weight-gradient sums, laid out as the CPU's
// [dW1 K*W*W][db1 K*W][dW2 K*W*W][db2 K*W][dWh O*W][dbh O]. Shared memory: two [TR, ld] stages.
template <typename T, int WM, bool EXACT>
__global__ void __launch_bounds__(128) backward_kernel(Stack<T> s, const T* gy, T* g_x0, T* g_adds, T* partials, int64_t P, int ld) {
  extern __shared__ unsigned char smem_bytes[];
  T* X = reinterpret_cast<T*>(smem_bytes);
  T* Y = X + blockDim.x * ld;
  const int W = EXACT ? WM : s.W, K = s.K, O = s.O;
  T* part = partials + int64_t(blockIdx.x) * P;
  T* p_w1 = part;
  T* p_b1 = p_w1 + K * W * W;
  T* p_w2 = p_b1 + K * W;
  T* p_b2 = p_w2 + K * W * W;
  T* p_wh = p_b2 + K * W;
  T* p_bh = p_wh + O * W;
  const int64_t tiles = (s.rows + blockDim.x - 1) / blockDim.x;
  const int t = threadIdx.x;
  for (int64_t tile = blockIdx.x; tile < tiles; tile += gridDim.x) {  // uniform over the CTA: the barriers below are safe
    const int64_t row = tile * blockDim.x + t;
    const bool valid = row < s.rows;
    T net[WM], r[WM], a[WM], d[WM];
    // The head: h = relu(net_K) (or net_K), dh = dy Wh, dWh += dy^T h.
    if (valid) {
      load_row<T, WM, EXACT>(s, row, net);
      for (int k = 0; k < K; ++k) block_forward<T, WM, EXACT>(s, k, row, net, r, a);
    } else {
#pragma unroll(EXACT ? WM : 1)
      for (int j = 0; j < WM; ++j) net[j] = T(0);
    }
    T g[kMaxOutputs];
#pragma unroll
    for (int q = 0; q < kMaxOutputs; ++q) g[q] = valid && q < O ? gy[row * O + q] : T(0);
#pragma unroll(EXACT ? WM : 1)
    for (int j = 0; j < WM; ++j)
      if (j < W) {
        const T h = valid ? (s.relu_head ? relu(net[j]) : net[j]) : T(0);
        Y[t * ld + j] = h;
        T dh = T(0);
#pragma unroll
        for (int q = 0; q < kMaxOutputs; ++q)
          if (q < O) dh += g[q] * s.wh[q * W + j];
        d[j] = s.relu_head && !(net[j] > T(0)) ? T(0) : dh;
      }
#pragma unroll
    for (int q = 0; q < kMaxOutputs; ++q)
      if (q < O) X[t * ld + q] = g[q];
    __syncthreads();
    add_tile_products(p_wh, p_bh, X, Y, O, W, ld);
    __syncthreads();
    for (int k = K - 1; k >= 0; --k) {
      if (valid) {  // r_k, a_k from x0
        load_row<T, WM, EXACT>(s, row, net);
        for (int kk = 0; kk <= k; ++kk) block_forward<T, WM, EXACT>(s, kk, row, net, r, a);
      } else {
#pragma unroll(EXACT ? WM : 1)
        for (int j = 0; j < WM; ++j) r[j] = a[j] = T(0);
      }
      // dW2_k += d^T a, db2_k += d.
      stage_row<T, WM, EXACT>(s, X, Y, ld, d, a);
      __syncthreads();
      add_tile_products(p_w2 + k * W * W, p_b2 + k * W, X, Y, W, W, ld);
      __syncthreads();
      // du = (W2^T d) * [a > 0], kept in net (no longer needed).
      masked_transposed_product<T, WM, EXACT>(s, s.w2 + int64_t(k) * W * W, d, nullptr, a, net);
      // dW1_k += du^T r, db1_k += du.
      stage_row<T, WM, EXACT>(s, X, Y, ld, net, r);
      __syncthreads();
      add_tile_products(p_w1 + k * W * W, p_b1 + k * W, X, Y, W, W, ld);
      __syncthreads();
      // dx = (d + W1^T du) * [r > 0]: the gradient of block k's input, of adds_k, and the next d (via a).
      masked_transposed_product<T, WM, EXACT>(s, s.w1 + int64_t(k) * W * W, net, d, r, a);
#pragma unroll(EXACT ? WM : 1)
      for (int j = 0; j < WM; ++j)
        if (j < W) d[j] = a[j];
      if (valid && g_adds) {
#pragma unroll(EXACT ? WM : 1)
        for (int j = 0; j < WM; ++j)
          if (j < W) g_adds[row * int64_t(K) * W + int64_t(k) * W + j] = d[j];
      }
    }
    if (valid && g_x0) {
#pragma unroll(EXACT ? WM : 1)
      for (int j = 0; j < WM; ++j)
        if (j < W) g_x0[row * W + j] = d[j];
    }
  }
}

// out[e] = sum over the CTAs c of partials[c * P + e], c in order, in double; out is split into the
// six gradients (any null: not wanted).
template <typename T>
__global__ void reduce_partials(const T* partials, int ctas, int64_t P, T* g_w1, T* g_b1, T* g_w2, T* g_b2, T* g_wh, T* g_bh,
                                int64_t kww, int64_t kw, int64_t ow) {
  const int64_t e = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (e >= P) return;
  double acc = 0;
  for (int c = 0; c < ctas; ++c) acc += double(partials[int64_t(c) * P + e]);
  int64_t i = e;
  T* const outs[6] = {g_w1, g_b1, g_w2, g_b2, g_wh, g_bh};
  const int64_t sizes[6] = {kww, kw, kww, kw, ow, P - 2 * kww - 2 * kw - ow};
  for (int b = 0; b < 6; ++b) {
    if (i < sizes[b]) {
      if (outs[b]) outs[b][i] = T(acc);
      return;
    }
    i -= sizes[b];
  }
}

template <typename T>
Stack<T> stack_of(const cpu::ResidualFcStackDims& d, const Tensor& x0, const Tensor& adds, const Tensor& w1, const Tensor& b1,
                  const Tensor& w2, const Tensor& b2, const Tensor& head_w, const Tensor& head_b, bool relu_head) {
  if (d.width > kMaxWidth) fail("width " + std::to_string(d.width) + " is above the kernels' " + std::to_string(kMaxWidth));
  if (d.outputs > kMaxOutputs) fail("head width " + std::to_string(d.outputs) + " is above the kernels' " + std::to_string(kMaxOutputs));
  return Stack<T>{d.rows, int(d.width), int(d.blocks), int(d.outputs), relu_head, x0.data<T>(), adds.defined() ? adds.data<T>() : nullptr,
                  w1.data<T>(), b1.data<T>(), w2.data<T>(), b2.data<T>(), head_w.data<T>(), head_b.defined() ? head_b.data<T>() : nullptr};
}

template <typename T>
T* ptr(const Tensor& t) { return t.defined() ? t.data<T>() : nullptr; }

// Runs F<WM, EXACT> for the width: fully unrolled kernels for the model's widths (16, 32: every weight
// offset a constant, the row in registers), one rolled kernel for any other W <= 64 (its arrays in
// local memory: correct, not fast; unrolling it too made this file take minutes to compile).
template <typename F>
void by_width(int W, F&& f) {
  if (W == 32) f(std::integral_constant<int, 32>{}, std::true_type{});
  else if (W == 16) f(std::integral_constant<int, 16>{}, std::true_type{});
  else f(std::integral_constant<int, kMaxWidth>{}, std::false_type{});
}

}  // namespace

void residual_fc_stack_forward(const Tensor& x0, const Tensor& adds, const Tensor& w1, const Tensor& b1,
                               const Tensor& w2, const Tensor& b2, const Tensor& head_w, const Tensor& head_b,
                               bool relu_head, const Tensor& y) {
  detail::require_cuda("residual_fc_stack", {&x0, &adds, &w1, &b1, &w2, &b2, &head_w, &head_b, &y});
  const auto d = cpu::residual_fc_stack_dims(x0, adds, w1, b1, w2, b2, head_w, head_b);
  cpu::residual_fc_stack_check_output(x0, d, y, "y");
  if (d.rows == 0) return;
  VIGT_CUDA_DISPATCH_FLOATING(x0.dtype(), "residual_fc_stack", [&] {
    using T = scalar_t;
    const Stack<T> s = stack_of<T>(d, x0, adds, w1, b1, w2, b2, head_w, head_b, relu_head);
    by_width(s.W, [&](auto wm, auto exact) {
      forward_kernel<T, decltype(wm)::value, decltype(exact)::value><<<detail::grid_for(d.rows, 128), 128>>>(s, y.data<T>());
      detail::check_launch("residual_fc_stack_forward");
    });
  });
}

void residual_fc_stack_backward(const Tensor& gy, const Tensor& x0, const Tensor& adds, const Tensor& w1,
                                const Tensor& b1, const Tensor& w2, const Tensor& b2, const Tensor& head_w,
                                const Tensor& head_b, bool relu_head, const Tensor& g_x0, const Tensor& g_adds,
                                const Tensor& g_w1, const Tensor& g_b1, const Tensor& g_w2, const Tensor& g_b2,
                                const Tensor& g_head_w, const Tensor& g_head_b) {
  detail::require_cuda("residual_fc_stack_backward", {&gy, &x0, &adds, &w1, &b1, &w2, &b2, &head_w, &head_b, &g_x0, &g_adds, &g_w1, &g_b1,
                                                      &g_w2, &g_b2, &g_head_w, &g_head_b});
  const auto d = cpu::residual_fc_stack_dims(x0, adds, w1, b1, w2, b2, head_w, head_b);
  cpu::residual_fc_stack_check_output(x0, d, gy, "gy");
  cpu::residual_fc_stack_check_grads(x0, adds, w1, b1, w2, b2, head_w, d, g_x0, g_adds, g_w1, g_b1, g_w2, g_b2, g_head_w, g_head_b);
  VIGT_CUDA_DISPATCH_FLOATING(x0.dtype(), "residual_fc_stack_backward", [&] {
    using T = scalar_t;
    const Stack<T> s = stack_of<T>(d, x0, adds, w1, b1, w2, b2, head_w, head_b, relu_head);
    const int64_t W = d.width, K = d.blocks, O = d.outputs;
    const int64_t P = 2 * K * W * W + 2 * K * W + O * W + O;  // the partial layout above
    // A tile's two [TR, ld] stages stay under the 48 KiB of static-size shared memory: 128 rows of
    // f32 up to W = 32, fewer for f64 and wider stacks.
    const int ld = int(std::max(W, O)) + 1;
    const int tr = sizeof(T) * ld <= 4 * 33 ? 128 : (sizeof(T) * ld <= 8 * 33 ? 64 : 32);
    const size_t smem = 2 * size_t(tr) * size_t(ld) * sizeof(T);
    const int64_t tiles = (d.rows + tr - 1) / tr;
    const int ctas = int(std::max<int64_t>(1, std::min<int64_t>(tiles, kMaxCtas)));
    Tensor partials = zeros({ctas, P}, x0.dtype(), Device::cuda);
    if (d.rows > 0)
      by_width(s.W, [&](auto wm, auto exact) {
        backward_kernel<T, decltype(wm)::value, decltype(exact)::value><<<ctas, tr, smem>>>(s, gy.data<T>(), ptr<T>(g_x0), ptr<T>(g_adds),
                                                                                              partials.data<T>(), P, ld);
        detail::check_launch("residual_fc_stack_backward");
      });
    reduce_partials<T><<<detail::grid_for(P, 256), 256>>>(partials.data<T>(), ctas, P, ptr<T>(g_w1), ptr<T>(g_b1), ptr<T>(g_w2),
                                                          ptr<T>(g_b2), ptr<T>(g_head_w), ptr<T>(g_head_b), K * W * W, K * W, O * W);
    detail::check_launch("residual_fc_stack_reduce_partials");
  });
}

}  // namespace vigt::cuda

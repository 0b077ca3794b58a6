#pragma once
// The row-block algorithm of the fused ResNet-FC stack (the formulas are in residual_fc_stack.h).
//
// It is written once here and compiled twice: in residual_fc_stack.cpp with the portable product
// (float and double, baseline x86-64) and in residual_fc_stack_avx512.cpp with the AVX-512 product
// (float; the elementwise loops also vectorize under that file's -m flags). Each file instantiates
// RowBlock with a Product type of its own anonymous namespace, so the two builds never share an
// out-of-line function the linker could pick for the other (an AVX-512 body reached on a CPU without
// it). For the same reason nothing here calls into the standard library: raw loops only.
//
// Product::run(P, J, W, a, sp, sj, b, bias, accumulate, c) is the one product the stack needs:
//   c[p, 0:W] = init_p + sum_{j < J} a[p*sp + j*sj] * b[j*W + 0:W]       (p < P; c and b rows W wide)
//   init_p = c[p, :] when accumulate, else bias[0:W] (or 0 when bias is null).
// With (sp, sj) = (W, 1) it is rows times a matrix; with (1, W) it is a transposed activation block
// times another, the weight gradient dW += D^T A summed over the block's rows.
#include <cstdint>

namespace vigt::cpu::residual_fc_stack_detail {

inline constexpr int64_t kBlockRows = 64;   // rows kept in cache through every layer (64 x 32 floats = 8 KiB a buffer)
inline constexpr int64_t kGroupRows = 256;  // at most M / 256 weight-gradient groups ...
inline constexpr int64_t kMaxGroups = 64;   // ... and at most 64 (partials: 64 x 42 KiB at K = 5, W = 32)

template <typename T>
struct Operands {  // row-major, contiguous; adds and head_b may be null
  int64_t rows = 0, width = 0, blocks = 0, outputs = 0;
  bool relu_head = true;
  const T* x0 = nullptr;      // [M, W]
  const T* adds = nullptr;    // [M, K*W]
  const T* w1 = nullptr;      // [K*W, W]  block k's fc1 is rows kW .. kW+W-1 (out x in)
  const T* b1 = nullptr;      // [K*W]
  const T* w2 = nullptr;      // [K*W, W]
  const T* b2 = nullptr;      // [K*W]
  const T* head_w = nullptr;  // [O, W]
  const T* head_b = nullptr;  // [O]
  const T* w1t = nullptr;     // [K, W, W]  w1t[k][j][o] = w1[kW + o][j]: the forward's B operand
  const T* w2t = nullptr;     // [K, W, W]
};

// Elements of one weight-gradient partial: [dW1 K*W*W][db1 K*W][dW2 K*W*W][db2 K*W][dWh O*W][dbh O].
inline constexpr int64_t partial_size(int64_t W, int64_t K, int64_t O) { return 2 * K * W * W + 2 * K * W + O * W + O; }
// Scratch elements one thread needs: forward net, r, u; backward r_k and a_k of every block, net, dnet, da.
inline constexpr int64_t forward_scratch(int64_t W) { return 3 * kBlockRows * W; }
inline constexpr int64_t backward_scratch(int64_t W, int64_t K) { return (2 * K + 3) * kBlockRows * W; }

template <typename T, typename Product>
struct RowBlock {
  static void relu(const T* x, T* y, int64_t n) {
    for (int64_t e = 0; e < n; ++e) y[e] = x[e] > T(0) ? x[e] : T(0);
  }
  static void mask(T* d, const T* act, int64_t n) {  // d *= [act > 0] (act = relu(pre), so act > 0 iff pre > 0)
    for (int64_t e = 0; e < n; ++e) d[e] = act[e] > T(0) ? d[e] : T(0);
  }
  static void add_columns(T* c, const T* v, int64_t rows, int64_t W, int64_t ldv) {  // c[i, :] += v[i*ldv + :]
    for (int64_t i = 0; i < rows; ++i)
      for (int64_t w = 0; w < W; ++w) c[i * W + w] += v[i * ldv + w];
  }
  static void store_columns(T* dst, int64_t ld, const T* src, int64_t rows, int64_t W) {
    for (int64_t i = 0; i < rows; ++i)
      for (int64_t w = 0; w < W; ++w) dst[i * ld + w] = src[i * W + w];
  }
  static void column_sums(T* s, const T* d, int64_t rows, int64_t W) {  // s[w] += sum_i d[i, w]
    for (int64_t i = 0; i < rows; ++i)
      for (int64_t w = 0; w < W; ++w) s[w] += d[i * W + w];
  }

  // Block k of rows held in net [n, W]: r_k = relu(net + adds_k); a_k = relu(r_k W1^T + b1); net = r_k + b2 + a_k W2^T.
  static void block_forward(const Operands<T>& o, int64_t k, int64_t r0, int64_t n, T* net, T* r, T* a) {
    const int64_t W = o.width, KW = o.blocks * W;
    if (o.adds) add_columns(net, o.adds + r0 * KW + k * W, n, W, KW);
    relu(net, r, n * W);
    Product::run(n, W, W, r, W, 1, o.w1t + k * W * W, o.b1 + k * W, false, a);
    relu(a, a, n * W);
    const T* b2 = o.b2 + k * W;
    for (int64_t i = 0; i < n; ++i)
      for (int64_t w = 0; w < W; ++w) net[i * W + w] = r[i * W + w] + b2[w];
    Product::run(n, W, W, a, W, 1, o.w2t + k * W * W, nullptr, true, net);
  }

  // Rows [r0, r0 + n), n <= kBlockRows: y[r0 + i, :] for each row. scratch: forward_scratch(W).
  static void forward(const Operands<T>& o, int64_t r0, int64_t n, T* scratch, T* y) {
    const int64_t W = o.width, O = o.outputs;
    T* net = scratch;
    T* r = net + kBlockRows * W;
    T* a = r + kBlockRows * W;
    store_columns(net, W, o.x0 + r0 * W, n, W);
    for (int64_t k = 0; k < o.blocks; ++k) block_forward(o, k, r0, n, net, r, a);
    for (int64_t i = 0; i < n; ++i)
      for (int64_t q = 0; q < O; ++q) {
        T s = o.head_b ? o.head_b[q] : T(0);
        for (int64_t w = 0; w < W; ++w) {
          const T h = net[i * W + w];
          s += (o.relu_head && !(h > T(0)) ? T(0) : h) * o.head_w[q * W + w];
        }
        y[(r0 + i) * O + q] = s;
      }
  }

  // Rows [r0, r0 + n): recompute, then the chain rule back (residual_fc_stack.h). Writes the rows of
  // g_x0 [M, W] and g_adds [M, K*W] (either may be null) and adds this block's weight-gradient sums
  // into `partial` (partial_size elements). gy [M, O]. scratch: backward_scratch(W, K).
  static void backward(const Operands<T>& o, const T* gy, int64_t r0, int64_t n, T* scratch, T* g_x0, T* g_adds,
                       T* partial) {
    const int64_t W = o.width, K = o.blocks, O = o.outputs, KW = K * W, RW = kBlockRows * W;
    T* rk = scratch;           // [K][R, W]
    T* ak = rk + K * RW;       // [K][R, W]
    T* net = ak + K * RW;      // [R, W]
    T* dnet = net + RW;        // [R, W]
    T* da = dnet + RW;         // [R, W]
    T* p_w1 = partial;
    T* p_b1 = p_w1 + K * W * W;
    T* p_w2 = p_b1 + KW;
    T* p_b2 = p_w2 + K * W * W;
    T* p_wh = p_b2 + KW;
    T* p_bh = p_wh + O * W;

    store_columns(net, W, o.x0 + r0 * W, n, W);
    for (int64_t k = 0; k < K; ++k) block_forward(o, k, r0, n, net, rk + k * RW, ak + k * RW);

    const T* g = gy + r0 * O;
    const T* h = net;
    if (o.relu_head) { relu(net, da, n * W); h = da; }
    Product::run(O, n, W, g, 1, O, h, nullptr, true, p_wh);  // dWh += dy^T h
    for (int64_t i = 0; i < n; ++i)
      for (int64_t q = 0; q < O; ++q) p_bh[q] += g[i * O + q];
    Product::run(n, O, W, g, O, 1, o.head_w, nullptr, false, dnet);  // dh = dy Wh
    if (o.relu_head) mask(dnet, net, n * W);

    for (int64_t k = K - 1; k >= 0; --k) {
      const T* r = rk + k * RW;
      const T* a = ak + k * RW;
      column_sums(p_b2 + k * W, dnet, n, W);
      Product::run(W, n, W, dnet, 1, W, a, nullptr, true, p_w2 + k * W * W);  // dW2 += dnet^T a
      Product::run(n, W, W, dnet, W, 1, o.w2 + k * W * W, nullptr, false, da);  // da = dnet W2
      mask(da, a, n * W);                                                        // du
      column_sums(p_b1 + k * W, da, n, W);
      Product::run(W, n, W, da, 1, W, r, nullptr, true, p_w1 + k * W * W);    // dW1 += du^T r
      Product::run(n, W, W, da, W, 1, o.w1 + k * W * W, nullptr, true, dnet);  // dr = dnet + du W1
      mask(dnet, r, n * W);                                                      // dx
      if (g_adds) store_columns(g_adds + r0 * KW + k * W, KW, dnet, n, W);
    }
    if (g_x0) store_columns(g_x0 + r0 * W, W, dnet, n, W);
  }
};

// The AVX-512 build of RowBlock<float, ...> (residual_fc_stack_avx512.cpp), for W a multiple of 16 up to 64.
bool avx512_supports_width(int64_t W);
void forward_rows_avx512(const Operands<float>& o, int64_t r0, int64_t n, float* scratch, float* y);
void backward_rows_avx512(const Operands<float>& o, const float* gy, int64_t r0, int64_t n, float* scratch,
                          float* g_x0, float* g_adds, float* partial);

}  // namespace vigt::cpu::residual_fc_stack_detail

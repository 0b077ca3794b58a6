// matmul and linear: shape logic and the mapping of strided views onto the row-major GEMM.
//
// A GEMM operand is a row-major matrix with a leading dim: element (i, j) of an r x c matrix sits at
// i * ld + j (Trans::no) or, for a matrix stored transposed, at j * ld + i (Trans::yes). A view with
// strides (rs, cs) is the first kind when cs == 1 and the second when rs == 1, so transposed views
// (k^T in attention, w^T in linear) and slices of packed buffers cost no copy. Batch dims are merged
// where their strides allow (make_strided_plan) and the innermost run becomes one *_batched call.
#include "autograd/profile.h"
#include "autograd/ops/linalg.h"

#include <array>

#include "autograd/autocast.h"
#include "autograd/engine.h"
#include "autograd/ops/dispatch.h"
#include "autograd/ops/reduce.h"
#include "autograd/ops/view_ops.h"
#include "autograd/saved_tensor.h"
#include "kernels/cpu/elementwise.h"
#include "kernels/cpu/gemm.h"
#include "kernels/cuda/linalg.h"
#include "kernels/cuda/reduce.h"
#include "tensor/strided_loop.h"
#include "tensor/view.h"

namespace vigt {

using autograd::Node;
using autograd::SavedTensor;
using cpu::Trans;

namespace {

struct MatLayout {
  bool ok = false;
  Trans trans = Trans::no;
  int64_t ld = 0;
};

// How an r x c view with strides (rs, cs) reads as a GEMM operand, if it does.
MatLayout layout_of(int64_t r, int64_t c, int64_t rs, int64_t cs) {
  if (cs == 1 || c == 1) {
    const int64_t ld = r == 1 ? std::max<int64_t>(c, 1) : rs;
    if (ld >= std::max<int64_t>(c, 1)) return {true, Trans::no, ld};
  }
  if (rs == 1 || r == 1) {
    const int64_t ld = c == 1 ? std::max<int64_t>(r, 1) : cs;
    if (ld >= std::max<int64_t>(r, 1)) return {true, Trans::yes, ld};
  }
  return {};
}

MatLayout layout_of(const Tensor& t) {
  const int64_t n = t.dim();
  return layout_of(t.shape()[n - 2], t.shape()[n - 1], t.strides()[n - 2], t.strides()[n - 1]);
}

// c [batch..., m, n] (contiguous) = a [batch..., m, k] @ b [batch..., k, n] + beta * c.
// a and b: any strides over the same batch shape (stride 0 for broadcast batch dims is fine).
template <typename T>
void bmm_typed(Tensor a, Tensor b, const Tensor& c, T beta) {
  const int64_t nd = a.dim();
  const int64_t m = a.shape()[nd - 2], k = a.shape()[nd - 1], n = b.shape()[nd - 1];
  MatLayout la = layout_of(a), lb = layout_of(b);
  if (!la.ok) { a = contiguous_copy(a); la = layout_of(a); }  // e.g. both matrix strides > 1, or a stride 0
  if (!lb.ok) { b = contiguous_copy(b); lb = layout_of(b); }
  const Shape batch(a.shape().begin(), a.shape().end() - 2);
  const Shape sa(a.strides().begin(), a.strides().end() - 2), sb(b.strides().begin(), b.strides().end() - 2),
      sc(c.strides().begin(), c.strides().end() - 2);
  const StridedPlan<3> plan = make_strided_plan<3>(batch, {&sa, &sb, &sc});
  const int64_t pd = int64_t(plan.shape.size());
  const int64_t inner = plan.shape[pd - 1];
  const int64_t outer = shape_numel(batch) / std::max<int64_t>(inner, 1);
  const T* ap = a.data<T>();
  const T* bp = b.data<T>();
  T* cp = c.data<T>();
  std::array<int64_t, 16> idx{};
  if (pd - 1 > int64_t(idx.size())) throw std::invalid_argument("matmul: too many batch dims " + shape_str(batch));
  for (int64_t o = 0; o < outer; ++o) {
    std::array<int64_t, 3> off{};
    for (int64_t d = 0; d < pd - 1; ++d)
      for (int q = 0; q < 3; ++q) off[q] += idx[d] * plan.strides[q][d];
    if constexpr (std::is_same_v<T, float>)
      cpu::sgemm_batched(la.trans, lb.trans, m, n, k, 1.0f, ap + off[0], la.ld, plan.strides[0][pd - 1], bp + off[1], lb.ld,
                         plan.strides[1][pd - 1], beta, cp + off[2], std::max<int64_t>(n, 1), plan.strides[2][pd - 1], inner);
    else
      cpu::dgemm_batched(la.trans, lb.trans, m, n, k, 1.0, ap + off[0], la.ld, plan.strides[0][pd - 1], bp + off[1], lb.ld,
                         plan.strides[1][pd - 1], beta, cp + off[2], std::max<int64_t>(n, 1), plan.strides[2][pd - 1], inner);
    for (int64_t d = pd - 2; d >= 0; --d) {
      if (++idx[d] < plan.shape[d]) break;
      idx[d] = 0;
    }
  }
}

void bmm_into(const Tensor& a, const Tensor& b, const Tensor& c, double beta) {
  if (shape_numel(c.shape()) == 0) return;
  if (c.device() == Device::cuda) return cuda::bmm(a, b, c, beta);
  VIGT_DISPATCH_FLOATING(a.dtype(), "matmul", [&] { bmm_typed<scalar_t>(a, b, c, scalar_t(beta)); });
}

// y2 [M, out] (contiguous) = x2 [M, in] @ wt [in, out] + b, with the bias added in the GEMM's epilogue
// (sgemm_bias, or the CUDA GEMM's bias epilogue: no pass that first copies b into every row of y).
// False when the operands' layout (CPU) or dtype (f64 on CUDA) does not allow it; the caller then
// copies the bias and accumulates with beta = 1 (bitwise the same).
bool linear_bias_fused(const Tensor& x2, const Tensor& wt, const Tensor& b, const Tensor& y2) {
  if (x2.device() == Device::cuda) {
    if (x2.dtype() == DType::f64) return false;  // the f64 kernel has no epilogue
    cuda::bmm(x2, wt, y2, 0.0, b);
    return true;
  }
  if (x2.dtype() != DType::f32 && x2.dtype() != DType::f64) return false;
  const MatLayout la = layout_of(x2), lb = layout_of(wt);
  if (!la.ok || !lb.ok || (b.shape()[0] > 1 && b.strides()[0] != 1)) return false;
  const int64_t m = x2.shape()[0], k = x2.shape()[1], n = wt.shape()[1];
  if (x2.dtype() == DType::f32)
    cpu::sgemm_bias(la.trans, lb.trans, m, n, k, 1.0f, x2.data<float>(), la.ld, wt.data<float>(), lb.ld, 0.0f, y2.data<float>(),
                    std::max<int64_t>(n, 1), b.data<float>());
  else
    cpu::dgemm_bias(la.trans, lb.trans, m, n, k, 1.0, x2.data<double>(), la.ld, wt.data<double>(), lb.ld, 0.0, y2.data<double>(),
                    std::max<int64_t>(n, 1), b.data<double>());
  return true;
}

// t's leading dims merged into one: a [rows, last] view, without a copy when the strides allow.
Tensor as_2d(const Tensor& t) {
  const int64_t cols = t.shape().back();
  const Shape s{shape_numel(Shape(t.shape().begin(), t.shape().end() - 1)), cols};
  if (view::view_strides(t, s)) return view::reshape_view(t, s);
  return view::reshape_view(contiguous_copy(t), s);
}

void check_matmul_inputs(const char* op, const Tensor& a, const Tensor& b) {
  ops_detail::device_of(op, {&a, &b});
  ops_detail::same_dtype(op, a, b);
  ops_detail::floating(op, a);
}

struct MatmulBackward final : Node {
  SavedTensor a, b;
  bool a_needs, b_needs;
  MatmulBackward(const Tensor& a, const Tensor& b) : a(a), b(b), a_needs(a.requires_grad()), b_needs(b.requires_grad()) {}
  std::string name() const override { return "matmul_backward"; }
  void release_saved() override { a.reset(); b.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    const Tensor& av = a.unpack(name());
    const Tensor& bv = b.unpack(name());
    // The product as it was computed: 1-D operands promoted, output [batch..., m, n].
    const Tensor a2 = av.dim() == 1 ? view::unsqueeze(av, 0) : av;
    const Tensor b2 = bv.dim() == 1 ? view::unsqueeze(bv, 1) : bv;
    const Shape batch = view::broadcast_shapes(Shape(a2.shape().begin(), a2.shape().end() - 2), Shape(b2.shape().begin(), b2.shape().end() - 2), "matmul");
    const int64_t m = a2.shape()[a2.dim() - 2], n = b2.shape()[b2.dim() - 1];
    Shape out_shape = batch;
    out_shape.push_back(m);
    out_shape.push_back(n);
    const Tensor g2 = reshape(g[0], out_shape);
    Tensor ga, gb;
    if (a_needs) ga = reshape(sum_to(matmul(g2, transpose(b2, -1, -2)), a2.shape()), av.shape());
    if (b_needs) {
      if (b2.dim() == 2 && !batch.empty())  // b shared by every batch entry: sum_i a_i^T g_i = A^T G, one GEMM with K = batch * m
        gb = matmul(transpose(as_2d(a2), 0, 1), as_2d(g2));
      else
        gb = sum_to(matmul(transpose(a2, -1, -2), g2), b2.shape());
      gb = reshape(gb, bv.shape());
    }
    return {ga, gb};
  }
};

// Saves the operands the forward's product read: x as [M, in] and w, both BF16 copies under autocast
// (autograd/autocast.h), so the gradients are products of the same rounded values.
struct LinearBackward final : Node {
  SavedTensor x, w;
  Shape x_shape;
  DType grad_dtype;  // the dtype of x, w and b themselves (f32 under autocast)
  bool x_needs, w_needs, b_needs;
  LinearBackward(const Tensor& x2, const Tensor& w_used, const Tensor& x, const Tensor& w, const Tensor& b)
      : x(x2), w(w_used), x_shape(x.shape()), grad_dtype(w.dtype()), x_needs(x.requires_grad()), w_needs(w.requires_grad()),
        b_needs(b.defined() && b.requires_grad()) {}
  std::string name() const override { return "linear_backward"; }
  void release_saved() override { x.reset(); w.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    const Tensor& xv = x.unpack(name());  // [M, in]
    const Tensor& wv = w.unpack(name());  // [out, in]
    const int64_t in = wv.shape()[1];
    const Tensor g2 = as_2d(g[0]);  // [M, out], grad_dtype
    Tensor g2p = g2;  // the products' operand (BF16 under autocast)
    Tensor gb;
    if (b_needs && g2.device() == Device::cuda && g2.dtype() == DType::f32 && wv.dtype() == DType::bf16 && g2.is_contiguous()) {
      // One pass over g for the cast and the bias gradient (the same bits as the separate sum).
      profile::ProfileScope part("linear_backward/cast_and_db");
      Tensor cast_g = empty(g2.shape(), DType::bf16, Device::cuda), sums = empty({g2.shape()[1]}, DType::f32, Device::cuda);
      if (cuda::cast_bf16_with_column_sums(g2, cast_g, sums)) {
        g2p = cast_g;
        gb = sums;
      }
    }
    if (wv.dtype() != g2p.dtype()) {
      profile::ProfileScope part("linear_backward/autocast_cast");
      g2p = cast(g2, wv.dtype());
    }
    Tensor gx, gw;
    // Nested profile rows: which of the three products dominates (a weight gradient over many rows
    // is a long-K product with few output tiles).
    if (x_needs) {
      profile::ProfileScope part("linear_backward/dx", 2.0 * double(g2.shape()[0]) * double(g2.shape()[1]) * double(in));
      if (profile::by_shape()) part.detail(profile::product_shape(g2.shape()[0], in, g2.shape()[1]));
      gx = empty(x_shape, grad_dtype, g2.device());
      bmm_into(g2p, wv, view::reshape_view(gx, {g2.shape()[0], in}), 0.0);  // [M, out] @ [out, in]
    }
    if (w_needs) {
      profile::ProfileScope part("linear_backward/dw", 2.0 * double(g2.shape()[0]) * double(g2.shape()[1]) * double(in));
      if (profile::by_shape()) part.detail(profile::product_shape(g2.shape()[1], in, g2.shape()[0]));
      gw = empty(wv.shape(), grad_dtype, g2.device());
      bmm_into(view::transpose(g2p, 0, 1), xv, gw, 0.0);  // [out, M] @ [M, in]
    }
    if (b_needs && !gb.defined()) {  // column sums of g straight from the kernel (the general reduce walks g column by column)
      profile::ProfileScope part("linear_backward/db");
      if (g2.device() == Device::cpu && cpu::column_sums_supported(g2, Tensor())) {
        gb = empty({g2.shape()[1]}, g2.dtype(), g2.device());
        cpu::column_sums(g2, Tensor(), gb);
      } else {
        gb = sum(g2, {0});
      }
    }
    return {gx, gw, gb};
  }
};

}  // namespace

Tensor matmul(const Tensor& a, const Tensor& b) {
  profile::ProfileScope scope("matmul");
  check_matmul_inputs("matmul", a, b);
  if (a.dim() == 0 || b.dim() == 0)
    throw std::invalid_argument("matmul: both operands need at least one dim, got " + shape_str(a.shape()) + " and " + shape_str(b.shape()));
  const Tensor a2 = a.dim() == 1 ? view::unsqueeze(a, 0) : a;  // [k] -> [1, k]
  const Tensor b2 = b.dim() == 1 ? view::unsqueeze(b, 1) : b;  // [k] -> [k, 1]
  const int64_t m = a2.shape()[a2.dim() - 2], k = a2.shape()[a2.dim() - 1];
  const int64_t kb = b2.shape()[b2.dim() - 2], n = b2.shape()[b2.dim() - 1];
  if (k != kb)
    throw std::invalid_argument("matmul: inner dims differ: " + shape_str(a.shape()) + " x " + shape_str(b.shape()) + " (" + std::to_string(k) +
                                " vs " + std::to_string(kb) + ")");
  const Shape batch = view::broadcast_shapes(Shape(a2.shape().begin(), a2.shape().end() - 2), Shape(b2.shape().begin(), b2.shape().end() - 2), "matmul");
  Shape full = batch;
  full.push_back(m);
  full.push_back(n);
  Tensor out_full = empty(full, a.dtype(), a.device());
  const int64_t rows = shape_numel(batch) * m;
  if (b2.dim() == 2 && a2.dim() > 2 && view::view_strides(a2, {rows, k})) {
    // b shared across a's batch: fold the batch into M, one GEMM instead of a batch of thin ones.
    bmm_into(view::reshape_view(a2, {rows, k}), b2, view::reshape_view(out_full, {rows, n}), 0.0);
  } else {
    Shape fa = batch, fb = batch;
    fa.push_back(m);
    fa.push_back(k);
    fb.push_back(k);
    fb.push_back(n);
    bmm_into(view::expand(a2, fa), view::expand(b2, fb), out_full, 0.0);
  }
  Shape out_shape = batch;
  if (a.dim() > 1) out_shape.push_back(m);
  if (b.dim() > 1) out_shape.push_back(n);
  Tensor out = view::reshape_view(out_full, out_shape);
  if (autograd::needs_grad({a, b})) autograd::record(std::make_shared<MatmulBackward>(a, b), {a, b}, {out});
  return out;
}

Tensor linear(const Tensor& x, const Tensor& w, const Tensor& b) {
  profile::ProfileScope scope("linear", 2.0 * double(x.numel() / std::max<int64_t>(1, x.size(-1))) * double(w.size(0)) * double(w.size(1)));
  check_matmul_inputs("linear", x, w);
  if (w.dim() != 2) throw std::invalid_argument("linear: weight must be [out, in], got " + shape_str(w.shape()));
  if (x.dim() < 1 || x.shape().back() != w.shape()[1])
    throw std::invalid_argument("linear: x " + shape_str(x.shape()) + " does not end in in_features = " + std::to_string(w.shape()[1]) + " of weight " + shape_str(w.shape()));
  const int64_t out = w.shape()[0];
  if (profile::by_shape()) scope.detail(profile::product_shape(x.numel() / w.shape()[1], out, w.shape()[1]));
  if (b.defined()) {
    ops_detail::device_of("linear", {&x, &b});
    ops_detail::same_dtype("linear", x, b);
    if (b.dim() != 1 || b.shape()[0] != out)
      throw std::invalid_argument("linear: bias " + shape_str(b.shape()) + " must be [" + std::to_string(out) + "] for weight " + shape_str(w.shape()));
  }
  // Under autocast the product reads BF16 copies of x and w and writes f32 (autograd/autocast.h).
  const bool bf16 = autograd::autocast_applies(x);
  Tensor x2 = as_2d(x), wp = w;  // [M, in], [out, in]
  if (bf16) {
    profile::ProfileScope part("linear/autocast_cast");
    x2 = cast(x2, DType::bf16);
    wp = cast(w, DType::bf16);
  }
  Shape out_shape = x.shape();
  out_shape.back() = out;
  Tensor y = empty(out_shape, x.dtype(), x.device());
  const Tensor y2 = view::reshape_view(y, {x2.shape()[0], out});
  const Tensor wt = view::transpose(wp, 0, 1);  // [in, out], read in place
  if (!(b.defined() && linear_bias_fused(x2, wt, b, y2))) {
    // Bias first, then C = x w^T + C: one pass over y fewer than adding it afterwards.
    if (b.defined()) copy_into(y2, view::expand(b, y2.shape()));
    bmm_into(x2, wt, y2, b.defined() ? 1.0 : 0.0);
  }
  if (autograd::needs_grad({x, w, b})) autograd::record(std::make_shared<LinearBackward>(x2, wp, x, w, b), {x, w, b}, {y});
  return y;
}

}  // namespace vigt

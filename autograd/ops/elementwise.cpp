#include "autograd/profile.h"

#include <algorithm>
#include "autograd/ops/elementwise.h"

#include "autograd/engine.h"
#include "autograd/grad_mode.h"
#include "autograd/ops/dispatch.h"
#include "autograd/ops/reduce.h"
#include "autograd/saved_tensor.h"
#include "kernels/cpu/elementwise.h"
#include "kernels/cuda/elementwise.h"
#include "kernels/cuda/elementwise.h"
#include "tensor/view.h"

namespace vigt {

using autograd::Node;
using autograd::SavedTensor;
using cpu::BinaryOp;
using cpu::UnaryOp;

namespace {

Tensor scalar_like(double v, const Tensor& like) { return full({}, v, like.dtype(), like.device()); }

// sum_to(gy * other, shape) (other undefined: sum_to(gy, shape)) in one pass, without the product as a
// temporary, when `shape` is gy's trailing dims (a row-broadcast operand: a bias, a LayerScale gamma);
// undefined when the layouts do not allow it (the caller then takes the general path).
Tensor sum_rows_to(const Tensor& gy, const Tensor& other, const Shape& shape) {
  if (gy.device() != Device::cpu || (other.defined() && (other.shape() != gy.shape() || other.device() != Device::cpu))) return Tensor();
  size_t lead = 0;
  while (lead < shape.size() && shape[lead] == 1) ++lead;
  const Shape tail(shape.begin() + int64_t(lead), shape.end());
  if (tail.empty() || tail.size() >= size_t(gy.dim()) || !std::equal(tail.begin(), tail.end(), gy.shape().end() - int64_t(tail.size())))
    return Tensor();
  const int64_t cols = shape_numel(tail), rows = cols == 0 ? 0 : gy.numel() / cols;
  if (rows == 0) return Tensor();
  auto as_rows = [&](const Tensor& t) { return view::view_strides(t, {rows, cols}) ? view::reshape_view(t, {rows, cols}) : Tensor(); };
  const Tensor g2 = as_rows(gy);
  const Tensor o2 = other.defined() ? as_rows(other) : Tensor();
  if (!g2.defined() || (other.defined() && !o2.defined()) || !cpu::column_sums_supported(g2, o2)) return Tensor();
  Tensor out = empty({cols}, gy.dtype(), gy.device());
  cpu::column_sums(g2, o2, out);
  return view::reshape_view(out, shape);
}

// --- unary --------------------------------------------------------------------------------------

struct UnaryBackward final : Node {
  UnaryOp op;
  SavedTensor x, y;
  UnaryBackward(UnaryOp op, const Tensor& x, const Tensor& y) : op(op), x(x), y(y) {}
  std::string name() const override { return std::string(cpu::unary_name(op)) + "_backward"; }
  void release_saved() override { x.reset(); y.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    const Tensor& xv = x.unpack(name());
    Tensor gx = empty(xv.shape(), xv.dtype(), xv.device());
    if (xv.device() == Device::cuda) cuda::unary_backward(op, g[0], xv, y.unpack(name()), gx);
    else cpu::unary_backward(op, g[0], xv, y.unpack(name()), gx);
    return {gx};
  }
};

Tensor unary_op(UnaryOp op, const Tensor& x) {
  profile::ProfileScope scope("elementwise");
  const char* name = cpu::unary_name(op);
  const Device dev = ops_detail::device_of(name, {&x});
  ops_detail::floating(name, x);
  Tensor y = empty(x.shape(), x.dtype(), x.device());
  if (dev == Device::cuda) cuda::unary(op, x, y);
  else cpu::unary(op, x, y);
  if (autograd::needs_grad({x})) autograd::record(std::make_shared<UnaryBackward>(op, x, y), {x}, {y});
  return y;
}

// --- binary -------------------------------------------------------------------------------------

struct BinaryBackward final : Node {
  BinaryOp op;
  SavedTensor a, b, out;
  bool a_needs, b_needs;
  BinaryBackward(BinaryOp op, const Tensor& a, const Tensor& b, const Tensor& out)
      : op(op), a_needs(a.requires_grad()), b_needs(b.requires_grad()) {
    // Save only what the derivative reads (add/sub read nothing).
    if (op != BinaryOp::add && op != BinaryOp::sub) { this->a = SavedTensor(a); this->b = SavedTensor(b); }
    if (op == BinaryOp::pow) this->out = SavedTensor(out);
  }
  std::string name() const override { return std::string(cpu::binary_name(op)) + "_backward"; }
  void release_saved() override { a.reset(); b.reset(); out.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    const Tensor& gy = g[0];
    const Shape& sa = input_shapes[0];
    const Shape& sb = input_shapes[1];
    Tensor ga, gb;
    switch (op) {
      case BinaryOp::add:
        if (a_needs && !(ga = sum_rows_to(gy, Tensor(), sa)).defined()) ga = sum_to(gy, sa);
        if (b_needs && !(gb = sum_rows_to(gy, Tensor(), sb)).defined()) gb = sum_to(gy, sb);
        break;
      case BinaryOp::sub:
        if (a_needs) ga = sum_to(gy, sa);
        if (b_needs) gb = sum_to(neg(gy), sb);
        break;
      case BinaryOp::mul:
        // A row-broadcast factor (LayerScale's gamma) gets its gradient as column sums of gy * other.
        if (a_needs && !(ga = sum_rows_to(gy, b.unpack(name()), sa)).defined()) ga = sum_to(mul(gy, b.unpack(name())), sa);
        if (b_needs && !(gb = sum_rows_to(gy, a.unpack(name()), sb)).defined()) gb = sum_to(mul(gy, a.unpack(name())), sb);
        break;
      case BinaryOp::div: {
        const Tensor& bv = b.unpack(name());
        if (a_needs) ga = sum_to(div(gy, bv), sa);
        if (b_needs) gb = sum_to(neg(div(mul(gy, a.unpack(name())), mul(bv, bv))), sb);
        break;
      }
      case BinaryOp::pow: {
        const Tensor& av = a.unpack(name());
        const Tensor& bv = b.unpack(name());
        if (a_needs) ga = sum_to(mul(gy, mul(bv, pow(av, sub(bv, 1.0)))), sa);
        // d/db a^b = a^b log a; defined as 0 where a == 0 and b > 0 (the limit), like PyTorch.
        if (b_needs) {
          Tensor lg = where(eq(av, zeros_like(av)), zeros_like(av), log(av));
          gb = sum_to(mul(gy, mul(out.unpack(name()), lg)), sb);
        }
        break;
      }
      case BinaryOp::maximum:
      case BinaryOp::minimum: {
        const Tensor& av = a.unpack(name());
        const Tensor& bv = b.unpack(name());
        // a wins where it is strictly better; ties give each side half.
        Tensor a_wins = op == BinaryOp::maximum ? gt(av, bv) : lt(av, bv);
        Tensor tie = eq(av, bv);
        Tensor zero = zeros({}, gy.dtype(), gy.device());
        Tensor half = mul(gy, 0.5);
        if (a_needs) ga = sum_to(where(a_wins, gy, where(tie, half, zero)), sa);
        if (b_needs) gb = sum_to(where(a_wins, zero, where(tie, half, gy)), sb);
        break;
      }
    }
    return {ga, gb};
  }
};

Tensor binary_op(BinaryOp op, const Tensor& a, const Tensor& b) {
  profile::ProfileScope scope("elementwise");
  const char* name = cpu::binary_name(op);
  const Device dev = ops_detail::device_of(name, {&a, &b});
  ops_detail::same_dtype(name, a, b);
  ops_detail::floating(name, a);
  const Shape shape = view::broadcast_shapes(a.shape(), b.shape(), name);
  Tensor out = empty(shape, a.dtype(), a.device());
  if (dev == Device::cuda) cuda::binary(op, view::expand(a, shape), view::expand(b, shape), out);
  else cpu::binary(op, view::expand(a, shape), view::expand(b, shape), out);
  if (autograd::needs_grad({a, b})) autograd::record(std::make_shared<BinaryBackward>(op, a, b, out), {a, b}, {out});
  return out;
}

Tensor compare_op(cpu::CompareOp op, const Tensor& a, const Tensor& b) {
  const Device dev = ops_detail::device_of("compare", {&a, &b});
  ops_detail::same_dtype("compare", a, b);
  const Shape shape = view::broadcast_shapes(a.shape(), b.shape(), "compare");
  Tensor out = empty(shape, DType::u8, a.device());
  if (dev == Device::cuda) cuda::compare(op, view::expand(a, shape), view::expand(b, shape), out);
  else cpu::compare(op, view::expand(a, shape), view::expand(b, shape), out);
  return out;
}

void check_inplace(const char* op, const Tensor& a) {
  if (autograd::grad_enabled() && a.requires_grad())
    throw std::logic_error(std::string(op) + ": in-place update of a tensor that requires grad; use the out-of-place op, or run under NoGradGuard (optimizer updates)");
}

// --- clamp, where ---------------------------------------------------------------------------------

struct ClampBackward final : Node {
  SavedTensor x;
  double lo, hi;
  ClampBackward(const Tensor& x, double lo, double hi) : x(x), lo(lo), hi(hi) {}
  std::string name() const override { return "clamp_backward"; }
  void release_saved() override { x.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    const Tensor& xv = x.unpack(name());
    Tensor gx = empty(xv.shape(), xv.dtype(), xv.device());
    if (xv.device() == Device::cuda) cuda::clamp_backward(g[0], xv, lo, hi, gx);
    else cpu::clamp_backward(g[0], xv, lo, hi, gx);
    return {gx};
  }
};

struct WhereBackward final : Node {
  SavedTensor cond;
  bool a_needs, b_needs;
  WhereBackward(const Tensor& c, bool a, bool b) : cond(c), a_needs(a), b_needs(b) {}
  std::string name() const override { return "where_backward"; }
  void release_saved() override { cond.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    const Tensor& c = cond.unpack(name());
    Tensor zero = zeros({}, g[0].dtype(), g[0].device());
    Tensor ga, gb;
    if (a_needs) ga = sum_to(where(c, g[0], zero), input_shapes[1]);
    if (b_needs) gb = sum_to(where(c, zero, g[0]), input_shapes[2]);
    return {Tensor(), ga, gb};
  }
};

}  // namespace

Tensor neg(const Tensor& x) { return unary_op(UnaryOp::neg, x); }
Tensor exp(const Tensor& x) { return unary_op(UnaryOp::exp, x); }
Tensor log(const Tensor& x) { return unary_op(UnaryOp::log, x); }
Tensor sqrt(const Tensor& x) { return unary_op(UnaryOp::sqrt, x); }
Tensor rsqrt(const Tensor& x) { return unary_op(UnaryOp::rsqrt, x); }
Tensor abs(const Tensor& x) { return unary_op(UnaryOp::abs, x); }
Tensor relu(const Tensor& x) { return unary_op(UnaryOp::relu, x); }
Tensor gelu(const Tensor& x) { return unary_op(UnaryOp::gelu, x); }
Tensor sigmoid(const Tensor& x) { return unary_op(UnaryOp::sigmoid, x); }
Tensor tanh(const Tensor& x) { return unary_op(UnaryOp::tanh, x); }
Tensor softplus(const Tensor& x) { return unary_op(UnaryOp::softplus, x); }
Tensor sin(const Tensor& x) { return unary_op(UnaryOp::sin, x); }
Tensor cos(const Tensor& x) { return unary_op(UnaryOp::cos, x); }
Tensor square(const Tensor& x) { return unary_op(UnaryOp::square, x); }

Tensor add(const Tensor& a, const Tensor& b) { return binary_op(BinaryOp::add, a, b); }
Tensor sub(const Tensor& a, const Tensor& b) { return binary_op(BinaryOp::sub, a, b); }
Tensor mul(const Tensor& a, const Tensor& b) { return binary_op(BinaryOp::mul, a, b); }
Tensor div(const Tensor& a, const Tensor& b) { return binary_op(BinaryOp::div, a, b); }
Tensor pow(const Tensor& a, const Tensor& b) { return binary_op(BinaryOp::pow, a, b); }
Tensor maximum(const Tensor& a, const Tensor& b) { return binary_op(BinaryOp::maximum, a, b); }
Tensor minimum(const Tensor& a, const Tensor& b) { return binary_op(BinaryOp::minimum, a, b); }
Tensor add(const Tensor& a, double b) { return add(a, scalar_like(b, a)); }
Tensor sub(const Tensor& a, double b) { return sub(a, scalar_like(b, a)); }
Tensor mul(const Tensor& a, double b) { return mul(a, scalar_like(b, a)); }
Tensor div(const Tensor& a, double b) { return div(a, scalar_like(b, a)); }
Tensor pow(const Tensor& a, double exponent) { return pow(a, scalar_like(exponent, a)); }
Tensor rsub(double a, const Tensor& b) { return sub(scalar_like(a, b), b); }

Tensor clamp(const Tensor& x, double lo, double hi) {
  const Device dev = ops_detail::device_of("clamp", {&x});
  ops_detail::floating("clamp", x);
  if (lo > hi) throw std::invalid_argument("clamp: lo > hi");
  Tensor y = empty(x.shape(), x.dtype(), x.device());
  if (dev == Device::cuda) cuda::clamp(x, lo, hi, y);
  else cpu::clamp(x, lo, hi, y);
  if (autograd::needs_grad({x})) autograd::record(std::make_shared<ClampBackward>(x, lo, hi), {x}, {y});
  return y;
}

Tensor where(const Tensor& cond, const Tensor& a, const Tensor& b) {
  const Device dev = ops_detail::device_of("where", {&cond, &a, &b});
  ops_detail::same_dtype("where", a, b);
  const Shape shape = view::broadcast_shapes(view::broadcast_shapes(cond.shape(), a.shape(), "where"), b.shape(), "where");
  Tensor out = empty(shape, a.dtype(), a.device());
  Tensor c = view::expand(cond, shape);
  if (dev == Device::cuda) cuda::where(c, view::expand(a, shape), view::expand(b, shape), out);
  else cpu::where(c, view::expand(a, shape), view::expand(b, shape), out);
  if (autograd::needs_grad({a, b})) {
    // Save the mask in u8 at the broadcast shape so backward needs no conversion.
    Tensor mask = c;
    if (cond.dtype() != DType::u8) {
      mask = empty(shape, DType::u8, dev);
      const Tensor zero = view::expand(zeros({}, cond.dtype(), dev), shape);
      if (dev == Device::cuda) cuda::compare(cpu::CompareOp::ne, c, zero, mask);
      else cpu::compare(cpu::CompareOp::ne, c, zero, mask);
    }
    autograd::record(std::make_shared<WhereBackward>(mask, a.requires_grad(), b.requires_grad()), {cond, a, b}, {out});
  }
  return out;
}

Tensor eq(const Tensor& a, const Tensor& b) { return compare_op(cpu::CompareOp::eq, a, b); }
Tensor lt(const Tensor& a, const Tensor& b) { return compare_op(cpu::CompareOp::lt, a, b); }
Tensor le(const Tensor& a, const Tensor& b) { return compare_op(cpu::CompareOp::le, a, b); }
Tensor gt(const Tensor& a, const Tensor& b) { return compare_op(cpu::CompareOp::gt, a, b); }
Tensor ge(const Tensor& a, const Tensor& b) { return compare_op(cpu::CompareOp::ge, a, b); }
Tensor gt(const Tensor& a, double b) { return gt(a, scalar_like(b, a)); }
Tensor lt(const Tensor& a, double b) { return lt(a, scalar_like(b, a)); }

void add_(const Tensor& a, const Tensor& b) { axpy_(a, 1.0, b); }

void axpy_(const Tensor& a, double alpha, const Tensor& b) {
  check_inplace("axpy_", a);
  const Device dev = ops_detail::device_of("axpy_", {&a, &b});
  ops_detail::same_dtype("axpy_", a, b);
  if (dev == Device::cuda) cuda::axpby(1.0, a, alpha, view::expand(b, a.shape()), a);
  else cpu::axpby(1.0, a, alpha, view::expand(b, a.shape()), a);
  a.bump_version();
}

void mul_(const Tensor& a, double s) {
  check_inplace("mul_", a);
  const Device dev = ops_detail::device_of("mul_", {&a});
  if (dev == Device::cuda) cuda::binary(BinaryOp::mul, a, view::expand(scalar_like(s, a), a.shape()), a);
  else cpu::binary(BinaryOp::mul, a, view::expand(scalar_like(s, a), a.shape()), a);
  a.bump_version();
}

void zero_(const Tensor& a) {
  check_inplace("zero_", a);
  fill(a, 0.0);
}

}  // namespace vigt

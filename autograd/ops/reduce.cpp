#include "autograd/profile.h"
#include "autograd/ops/reduce.h"

#include "autograd/engine.h"
#include "autograd/ops/dispatch.h"
#include "autograd/ops/elementwise.h"
#include "autograd/ops/view_ops.h"
#include "autograd/saved_tensor.h"
#include "kernels/cpu/reduce.h"
#include "kernels/cuda/reduce.h"
#include "tensor/view.h"

namespace vigt {

using autograd::Node;
using autograd::SavedTensor;

namespace {

// The reduced dims as a sorted, wrapped, duplicate-free list (all dims when `dims` is empty).
std::vector<int64_t> normalize_dims(const Tensor& x, const std::vector<int64_t>& dims, const char* op) {
  std::vector<bool> on(x.dim(), dims.empty());
  for (int64_t d : dims) {
    const int64_t w = wrap_dim(d, x.dim(), op);
    if (on[w]) throw std::invalid_argument(std::string(op) + ": dim " + std::to_string(d) + " listed twice");
    on[w] = true;
  }
  std::vector<int64_t> out;
  for (int64_t d = 0; d < x.dim(); ++d)
    if (on[d]) out.push_back(d);
  return out;
}

Shape keepdim_shape(const Shape& shape, const std::vector<int64_t>& dims) {
  Shape s = shape;
  for (int64_t d : dims) s[d] = 1;
  return s;
}

Shape dropped_shape(const Shape& shape, const std::vector<int64_t>& dims) {
  Shape s;
  for (int64_t d = 0; d < int64_t(shape.size()); ++d)
    if (std::find(dims.begin(), dims.end(), d) == dims.end()) s.push_back(shape[d]);
  return s;
}

// grad of a reduction, in keepdim layout, expanded back over x's shape (a stride-0 view: no copy).
Tensor expand_back(const Tensor& g, const Shape& x_shape, const std::vector<int64_t>& dims) {
  return view::expand(view::reshape_view(g.is_contiguous() ? g : contiguous_copy(g), keepdim_shape(x_shape, dims)), x_shape);
}

struct SumBackward final : Node {
  std::vector<int64_t> dims;
  explicit SumBackward(std::vector<int64_t> d) : dims(std::move(d)) {}
  std::string name() const override { return "sum_backward"; }
  std::vector<Tensor> apply(std::vector<Tensor> g) override { return {expand_back(g[0], input_shapes[0], dims)}; }
};

struct ExtremumBackward final : Node {
  std::vector<int64_t> dims;
  SavedTensor x, out;  // out in keepdim layout
  ExtremumBackward(std::vector<int64_t> d, const Tensor& x, const Tensor& out) : dims(std::move(d)), x(x), out(out) {}
  std::string name() const override { return "max_backward"; }
  void release_saved() override { x.reset(); out.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    const Tensor& xv = x.unpack(name());
    Tensor mask = cast(eq(xv, view::expand(out.unpack(name()), xv.shape())), xv.dtype());
    Tensor count = sum(mask, dims, true);
    return {mul(div(expand_back(g[0], xv.shape(), dims), count), mask)};
  }
};

Tensor reduce_op(cpu::ReduceOp op, const Tensor& x, const std::vector<int64_t>& dims_in, bool keepdim, const char* name) {
  profile::ProfileScope scope("reduce");
  const Device dev = ops_detail::device_of(name, {&x});
  ops_detail::floating(name, x);
  const std::vector<int64_t> dims = normalize_dims(x, dims_in, name);
  Tensor out = empty(keepdim_shape(x.shape(), dims), x.dtype(), x.device());
  if (dev == Device::cuda) cuda::reduce(op, x, dims, out);
  else cpu::reduce(op, x, dims, out);
  Tensor saved_out = out;
  if (!keepdim) out = view::reshape_view(out, dropped_shape(x.shape(), dims));
  if (autograd::needs_grad({x})) {
    std::shared_ptr<Node> node;
    if (op == cpu::ReduceOp::sum) node = std::make_shared<SumBackward>(dims);
    else node = std::make_shared<ExtremumBackward>(dims, x, saved_out);
    autograd::record(node, {x}, {out});
  }
  return out;
}

int64_t reduced_count(const Tensor& x, const std::vector<int64_t>& dims_in, const char* op) {
  int64_t n = 1;
  for (int64_t d : normalize_dims(x, dims_in, op)) n *= x.shape()[d];
  return n;
}

}  // namespace

Tensor sum(const Tensor& x, const std::vector<int64_t>& dims, bool keepdim) { return reduce_op(cpu::ReduceOp::sum, x, dims, keepdim, "sum"); }
Tensor max(const Tensor& x, const std::vector<int64_t>& dims, bool keepdim) { return reduce_op(cpu::ReduceOp::max, x, dims, keepdim, "max"); }
Tensor min(const Tensor& x, const std::vector<int64_t>& dims, bool keepdim) { return reduce_op(cpu::ReduceOp::min, x, dims, keepdim, "min"); }

Tensor mean(const Tensor& x, const std::vector<int64_t>& dims, bool keepdim) {
  const int64_t n = reduced_count(x, dims, "mean");
  return div(sum(x, dims, keepdim), double(n));
}

Tensor var(const Tensor& x, const std::vector<int64_t>& dims, int64_t correction, bool keepdim) {
  const int64_t n = reduced_count(x, dims, "var");
  if (n - correction <= 0) throw std::invalid_argument("var: " + std::to_string(n) + " elements with correction " + std::to_string(correction));
  Tensor centered = sub(x, mean(x, dims, true));
  return div(sum(square(centered), dims, keepdim), double(n - correction));
}

Tensor sum_to(const Tensor& grad, const Shape& shape) {
  if (grad.shape() == shape) return grad;
  const int64_t lead = grad.dim() - int64_t(shape.size());
  if (lead < 0) throw std::invalid_argument("sum_to: cannot sum " + shape_str(grad.shape()) + " to the larger " + shape_str(shape));
  std::vector<int64_t> dims;
  for (int64_t d = 0; d < grad.dim(); ++d) {
    if (d < lead) dims.push_back(d);
    else if (shape[d - lead] == 1 && grad.shape()[d] != 1) dims.push_back(d);
    else if (shape[d - lead] != grad.shape()[d]) throw std::invalid_argument("sum_to: " + shape_str(grad.shape()) + " does not broadcast from " + shape_str(shape));
  }
  Tensor s = dims.empty() ? grad : sum(grad, dims, true);
  return reshape(s, shape);  // drops the leading dims, now of size 1
}

}  // namespace vigt

#include "autograd/ops/view_ops.h"

#include <numeric>

#include "autograd/engine.h"
#include "autograd/ops/reduce.h"
#include "tensor/view.h"

namespace vigt {

using autograd::Node;

namespace {

// A view op's node: backward is a function of the incoming gradient and the input's shape only.
template <typename Fn>
struct ViewBackward final : Node {
  std::string op;
  Fn fn;
  ViewBackward(std::string op, Fn fn) : op(std::move(op)), fn(std::move(fn)) {}
  std::string name() const override { return op + "_backward"; }
  std::vector<Tensor> apply(std::vector<Tensor> g) override { return {fn(g[0], input_shapes[0])}; }
};

template <typename Fn>
Tensor record_view(const char* op, const Tensor& x, Tensor out, Fn backward_fn) {
  if (autograd::needs_grad({x})) autograd::record(std::make_shared<ViewBackward<Fn>>(op, std::move(backward_fn)), {x}, {out});
  return out;
}

// Scatters g into a zero tensor of `shape` through the view `make_view` describes.
template <typename MakeView>
Tensor scatter_into_zeros(const Tensor& g, const Shape& shape, MakeView make_view) {
  Tensor full_grad = zeros(shape, g.dtype(), g.device());
  copy_into(make_view(full_grad), g);
  return full_grad;
}

}  // namespace

Tensor reshape(const Tensor& x, const Shape& shape) {
  const Shape target = view::infer_shape(shape, x.numel(), "reshape");
  Tensor out = view::view_strides(x, target) ? view::reshape_view(x, target) : view::reshape_view(contiguous_copy(x), target);
  return record_view("reshape", x, out, [](const Tensor& g, const Shape& in) { return reshape(g, in); });
}

Tensor flatten(const Tensor& x, int64_t start_dim, int64_t end_dim) {
  if (x.dim() == 0) return reshape(x, {1});
  start_dim = wrap_dim(start_dim, x.dim(), "flatten");
  end_dim = wrap_dim(end_dim, x.dim(), "flatten");
  Shape s;
  for (int64_t d = 0; d < start_dim; ++d) s.push_back(x.shape()[d]);
  int64_t merged = 1;
  for (int64_t d = start_dim; d <= end_dim; ++d) merged *= x.shape()[d];
  s.push_back(merged);
  for (int64_t d = end_dim + 1; d < x.dim(); ++d) s.push_back(x.shape()[d]);
  return reshape(x, s);
}

Tensor permute(const Tensor& x, const std::vector<int64_t>& dims) {
  Tensor out = view::permute(x, dims);
  std::vector<int64_t> inverse(dims.size());
  for (size_t i = 0; i < dims.size(); ++i) inverse[wrap_dim(dims[i], x.dim(), "permute")] = int64_t(i);
  return record_view("permute", x, out, [inverse](const Tensor& g, const Shape&) { return permute(g, inverse); });
}

Tensor transpose(const Tensor& x, int64_t d0, int64_t d1) {
  std::vector<int64_t> dims(x.dim());
  std::iota(dims.begin(), dims.end(), 0);
  std::swap(dims[wrap_dim(d0, x.dim(), "transpose")], dims[wrap_dim(d1, x.dim(), "transpose")]);
  return permute(x, dims);
}

Tensor slice(const Tensor& x, int64_t dim, int64_t start, int64_t end, int64_t step) {
  Tensor out = view::slice(x, dim, start, end, step);
  return record_view("slice", x, out, [dim, start, end, step](const Tensor& g, const Shape& in) {
    return scatter_into_zeros(g, in, [&](const Tensor& t) { return view::slice(t, dim, start, end, step); });
  });
}

Tensor narrow(const Tensor& x, int64_t dim, int64_t start, int64_t length) {
  view::narrow(x, dim, start, length);  // validates the range
  return slice(x, dim, start, start + length, 1);
}

Tensor select(const Tensor& x, int64_t dim, int64_t index) {
  Tensor out = view::select(x, dim, index);
  return record_view("select", x, out, [dim, index](const Tensor& g, const Shape& in) {
    // Selecting from a dim of size 1 drops it (the decoder's [B, F, 1, N] samples): the gradient is g
    // itself with the dim put back, a view - no zero fill, no copy, and g keeps its layout.
    const int64_t d = wrap_dim(dim, int64_t(in.size()), "select");
    if (in[size_t(d)] == 1) return view::unsqueeze(g, d);
    return scatter_into_zeros(g, in, [&](const Tensor& t) { return view::select(t, dim, index); });
  });
}

Tensor expand(const Tensor& x, const Shape& shape) {
  Tensor out = view::expand(x, shape);
  return record_view("expand", x, out, [](const Tensor& g, const Shape& in) { return sum_to(g, in); });
}

Tensor squeeze(const Tensor& x, int64_t dim) {
  Tensor out = view::squeeze(x, dim);
  return record_view("squeeze", x, out, [](const Tensor& g, const Shape& in) { return reshape(g, in); });
}

Tensor unsqueeze(const Tensor& x, int64_t dim) {
  Tensor out = view::unsqueeze(x, dim);
  return record_view("unsqueeze", x, out, [](const Tensor& g, const Shape& in) { return reshape(g, in); });
}

Tensor contiguous(const Tensor& x) {
  if (x.is_contiguous()) return x;
  return clone(x);
}

Tensor clone(const Tensor& x) {
  Tensor out = empty(x.shape(), x.dtype(), x.device());
  copy_into(out, x);
  return record_view("clone", x, out, [](const Tensor& g, const Shape&) { return g; });
}

Tensor to_dtype(const Tensor& x, DType dtype) {
  if (x.dtype() == dtype) return x;
  Tensor out = cast(x, dtype);
  const DType from = x.dtype();
  return record_view("to_dtype", x, out, [from](const Tensor& g, const Shape&) { return to_dtype(g, from); });
}

}  // namespace vigt

#include "autograd/profile.h"
#include "autograd/ops/index_ops.h"

#include "autograd/engine.h"
#include "autograd/ops/dispatch.h"
#include "autograd/ops/view_ops.h"
#include "autograd/saved_tensor.h"
#include "kernels/cpu/index.h"
#include "kernels/cuda/index.h"
#include "tensor/view.h"

namespace vigt {

using autograd::Node;
using autograd::SavedTensor;

namespace {

// --- concat / split ---------------------------------------------------------------------------

struct ConcatBackward final : Node {
  int64_t dim;
  std::vector<int64_t> sizes;
  ConcatBackward(int64_t dim, std::vector<int64_t> sizes) : dim(dim), sizes(std::move(sizes)) {}
  std::string name() const override { return "concat_backward"; }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    // Each input's gradient is its slab of g: a view, no copy (the engine adds out of place).
    std::vector<Tensor> out;
    int64_t start = 0;
    for (int64_t s : sizes) {
      out.push_back(view::narrow(g[0], dim, start, s));
      start += s;
    }
    return out;
  }
};

struct SplitBackward final : Node {
  int64_t dim;
  std::vector<int64_t> sizes;
  DType dtype;
  SplitBackward(int64_t dim, std::vector<int64_t> sizes, DType dtype) : dim(dim), sizes(std::move(sizes)), dtype(dtype) {}
  std::string name() const override { return "split_backward"; }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    Device dev = Device::cpu;
    for (const Tensor& gi : g)
      if (gi.defined()) dev = gi.device();
    Tensor gx = zeros(input_shapes[0], dtype, dev);
    int64_t start = 0;
    for (size_t i = 0; i < sizes.size(); ++i) {
      if (g[i].defined()) copy_into(view::narrow(gx, dim, start, sizes[i]), g[i]);  // undefined: zeros
      start += sizes[i];
    }
    return {gx};
  }
};

// --- index ops ----------------------------------------------------------------------------------

struct IndexSelectBackward final : Node {
  int64_t dim;
  SavedTensor idx;
  IndexSelectBackward(int64_t dim, const Tensor& idx) : dim(dim), idx(idx) {}
  std::string name() const override { return "index_select_backward"; }
  void release_saved() override { idx.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    Tensor gx = zeros(input_shapes[0], g[0].dtype(), g[0].device());
    if (gx.device() == Device::cuda) cuda::index_add(gx, dim, idx.unpack(name()), g[0]);
    else cpu::index_add(gx, dim, idx.unpack(name()), g[0]);
    return {gx, Tensor()};
  }
};

struct GatherBackward final : Node {
  int64_t dim;
  SavedTensor idx;
  GatherBackward(int64_t dim, const Tensor& idx) : dim(dim), idx(idx) {}
  std::string name() const override { return "gather_backward"; }
  void release_saved() override { idx.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    Tensor gx = zeros(input_shapes[0], g[0].dtype(), g[0].device());
    if (gx.device() == Device::cuda) cuda::scatter_add(gx, dim, idx.unpack(name()), g[0]);
    else cpu::scatter_add(gx, dim, idx.unpack(name()), g[0]);
    return {gx, Tensor()};
  }
};

struct ScatterAddBackward final : Node {
  int64_t dim;
  SavedTensor idx;
  bool x_needs, src_needs;
  ScatterAddBackward(int64_t dim, const Tensor& idx, bool x_needs, bool src_needs) : dim(dim), idx(idx), x_needs(x_needs), src_needs(src_needs) {}
  std::string name() const override { return "scatter_add_backward"; }
  void release_saved() override { idx.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    Tensor gsrc;
    if (src_needs) {
      const Tensor& iv = idx.unpack(name());
      gsrc = zeros(input_shapes[2], g[0].dtype(), g[0].device());
      // Only src's leading idx-shaped part was read; the rest of src gets zero gradient.
      const Tensor part = view::as_strided(gsrc, iv.shape(), gsrc.strides(), 0);
      if (gsrc.device() == Device::cuda) cuda::gather(g[0], dim, iv, part);
      else cpu::gather(g[0], dim, iv, part);
    }
    return {x_needs ? g[0] : Tensor(), Tensor(), gsrc};
  }
};

void check_index_rank(const char* op, const Tensor& x, const Tensor& idx) {
  if (idx.dtype() != DType::i64) throw std::invalid_argument(std::string(op) + ": index must be i64, got " + dtype_name(idx.dtype()));
  if (x.dim() == 0) throw std::invalid_argument(std::string(op) + ": x must have at least one dim");
  if (idx.dim() != x.dim())
    throw std::invalid_argument(std::string(op) + ": index " + shape_str(idx.shape()) + " must have the rank of x " + shape_str(x.shape()));
}

void check_fits(const char* op, const Tensor& idx, const Tensor& t, int64_t dim, bool except_dim, const char* what) {
  for (int64_t d = 0; d < t.dim(); ++d)
    if (!(except_dim && d == dim) && idx.shape()[d] > t.shape()[d])
      throw std::invalid_argument(std::string(op) + ": index " + shape_str(idx.shape()) + " is larger than " + what + " " + shape_str(t.shape()) +
                                  " in dim " + std::to_string(d));
}

}  // namespace

Tensor concat(const std::vector<Tensor>& tensors, int64_t dim_in) {
  profile::ProfileScope scope("concat");
  if (tensors.empty()) throw std::invalid_argument("concat: no tensors given");
  const Tensor& first = tensors[0];
  if (first.dim() == 0) throw std::invalid_argument("concat: zero-dim tensors cannot be concatenated (use stack)");
  const int64_t dim = wrap_dim(dim_in, first.dim(), "concat");
  Shape shape = first.shape();
  shape[dim] = 0;
  std::vector<int64_t> sizes;
  for (size_t i = 0; i < tensors.size(); ++i) {
    const Tensor& t = tensors[i];
    ops_detail::device_of("concat", {&first, &t});
    ops_detail::same_dtype("concat", first, t);
    bool ok = t.dim() == first.dim();
    for (int64_t d = 0; ok && d < t.dim(); ++d) ok = d == dim || t.shape()[d] == first.shape()[d];
    if (!ok)
      throw std::invalid_argument("concat: tensor " + std::to_string(i) + " has shape " + shape_str(t.shape()) + ", which differs from " +
                                  shape_str(first.shape()) + " outside dim " + std::to_string(dim));
    sizes.push_back(t.shape()[dim]);
    shape[dim] += t.shape()[dim];
  }
  Tensor out = empty(shape, first.dtype(), first.device());
  int64_t start = 0;
  for (size_t i = 0; i < tensors.size(); ++i) {
    if (sizes[i] > 0) copy_into(view::narrow(out, dim, start, sizes[i]), tensors[i]);
    start += sizes[i];
  }
  if (autograd::needs_grad(tensors)) autograd::record(std::make_shared<ConcatBackward>(dim, sizes), tensors, {out});
  return out;
}

Tensor stack(const std::vector<Tensor>& tensors, int64_t dim_in) {
  if (tensors.empty()) throw std::invalid_argument("stack: no tensors given");
  const int64_t dim = wrap_dim(dim_in, tensors[0].dim() + 1, "stack");
  std::vector<Tensor> parts;
  for (size_t i = 0; i < tensors.size(); ++i) {
    if (tensors[i].shape() != tensors[0].shape())
      throw std::invalid_argument("stack: tensor " + std::to_string(i) + " has shape " + shape_str(tensors[i].shape()) + ", tensor 0 has " +
                                  shape_str(tensors[0].shape()));
    parts.push_back(unsqueeze(tensors[i], dim));
  }
  return concat(parts, dim);
}

std::vector<Tensor> split(const Tensor& x, const std::vector<int64_t>& sizes, int64_t dim_in) {
  if (x.dim() == 0) throw std::invalid_argument("split: x must have at least one dim");
  const int64_t dim = wrap_dim(dim_in, x.dim(), "split");
  int64_t total = 0;
  for (int64_t s : sizes) {
    if (s < 0) throw std::invalid_argument("split: negative size " + std::to_string(s));
    total += s;
  }
  if (total != x.shape()[dim])
    throw std::invalid_argument("split: sizes sum to " + std::to_string(total) + " but x " + shape_str(x.shape()) + " has " +
                                std::to_string(x.shape()[dim]) + " in dim " + std::to_string(dim));
  std::vector<Tensor> out;
  int64_t start = 0;
  for (int64_t s : sizes) {
    out.push_back(view::narrow(x, dim, start, s));
    start += s;
  }
  if (autograd::needs_grad({x})) autograd::record(std::make_shared<SplitBackward>(dim, sizes, x.dtype()), {x}, out);
  return out;
}

Tensor index_select(const Tensor& x, int64_t dim_in, const Tensor& idx_in) {
  const bool gpu = ops_detail::device_of("index_select", {&x, &idx_in}) == Device::cuda;
  if (x.dim() == 0) throw std::invalid_argument("index_select: x must have at least one dim");
  if (idx_in.dim() > 1) throw std::invalid_argument("index_select: index must be 1-D, got " + shape_str(idx_in.shape()));
  const int64_t dim = wrap_dim(dim_in, x.dim(), "index_select");
  const Tensor idx = idx_in.dim() == 0 ? view::reshape_view(idx_in, {1}) : idx_in;
  gpu ? cuda::check_indices(idx, x.shape()[dim], "index_select") : cpu::check_indices(idx, x.shape()[dim], "index_select");
  Shape shape = x.shape();
  shape[dim] = idx.shape()[0];
  Tensor out = empty(shape, x.dtype(), x.device());
  gpu ? cuda::index_select(x, dim, idx, out) : cpu::index_select(x, dim, idx, out);
  if (autograd::needs_grad({x})) {
    ops_detail::floating("index_select", x);
    autograd::record(std::make_shared<IndexSelectBackward>(dim, idx), {x, idx_in}, {out});
  }
  return out;
}

Tensor gather(const Tensor& x, int64_t dim_in, const Tensor& idx) {
  const bool gpu = ops_detail::device_of("gather", {&x, &idx}) == Device::cuda;
  check_index_rank("gather", x, idx);
  const int64_t dim = wrap_dim(dim_in, x.dim(), "gather");
  check_fits("gather", idx, x, dim, true, "x");
  gpu ? cuda::check_indices(idx, x.shape()[dim], "gather") : cpu::check_indices(idx, x.shape()[dim], "gather");
  Tensor out = empty(idx.shape(), x.dtype(), x.device());
  gpu ? cuda::gather(x, dim, idx, out) : cpu::gather(x, dim, idx, out);
  if (autograd::needs_grad({x})) {
    ops_detail::floating("gather", x);
    autograd::record(std::make_shared<GatherBackward>(dim, idx), {x, idx}, {out});
  }
  return out;
}

Tensor scatter_add(const Tensor& x, int64_t dim_in, const Tensor& idx, const Tensor& src) {
  const bool gpu = ops_detail::device_of("scatter_add", {&x, &idx, &src}) == Device::cuda;
  ops_detail::same_dtype("scatter_add", x, src);
  ops_detail::floating("scatter_add", x);
  check_index_rank("scatter_add", x, idx);
  if (src.dim() != idx.dim()) throw std::invalid_argument("scatter_add: src " + shape_str(src.shape()) + " must have the rank of the index " + shape_str(idx.shape()));
  const int64_t dim = wrap_dim(dim_in, x.dim(), "scatter_add");
  check_fits("scatter_add", idx, x, dim, true, "x");
  check_fits("scatter_add", idx, src, dim, false, "src");
  gpu ? cuda::check_indices(idx, x.shape()[dim], "scatter_add") : cpu::check_indices(idx, x.shape()[dim], "scatter_add");
  Tensor out = empty(x.shape(), x.dtype(), x.device());
  copy_into(out, x);
  gpu ? cuda::scatter_add(out, dim, idx, src) : cpu::scatter_add(out, dim, idx, src);
  if (autograd::needs_grad({x, src}))
    autograd::record(std::make_shared<ScatterAddBackward>(dim, idx, x.requires_grad(), src.requires_grad()), {x, idx, src}, {out});
  return out;
}

}  // namespace vigt

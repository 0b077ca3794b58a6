#include "tensor/view.h"

#include <algorithm>

namespace vigt::view {

Tensor as_strided(const Tensor& t, const Shape& shape, const Shape& strides, int64_t offset) {
  if (shape.size() != strides.size()) throw std::invalid_argument("as_strided: shape and strides differ in rank");
  auto impl = std::make_shared<TensorImpl>();
  impl->storage = t.storage();
  impl->shape = shape;
  impl->strides = strides;
  impl->offset = offset;
  impl->dtype = t.dtype();
  // Bounds: the largest element reached must lie inside the storage.
  if (shape_numel(shape) > 0) {
    int64_t hi = offset, lo = offset;
    for (size_t d = 0; d < shape.size(); ++d) {
      const int64_t reach = (shape[d] - 1) * strides[d];
      (reach > 0 ? hi : lo) += reach;
    }
    if (lo < 0 || size_t(hi + 1) * dtype_size(t.dtype()) > t.storage()->nbytes())
      throw std::out_of_range("as_strided: view " + shape_str(shape) + " reaches outside its storage");
  }
  return Tensor(std::move(impl));
}

Shape infer_shape(const Shape& shape, int64_t numel, const char* op) {
  Shape out = shape;
  int64_t known = 1, infer_at = -1;
  for (size_t d = 0; d < out.size(); ++d) {
    if (out[d] == -1) {
      if (infer_at >= 0) throw std::invalid_argument(std::string(op) + ": only one dim can be -1 in " + shape_str(shape));
      infer_at = int64_t(d);
    } else if (out[d] < 0) {
      throw std::invalid_argument(std::string(op) + ": negative size in " + shape_str(shape));
    } else {
      known *= out[d];
    }
  }
  if (infer_at >= 0) {
    if (known == 0 || numel % known != 0)
      throw std::invalid_argument(std::string(op) + ": cannot infer -1 in " + shape_str(shape) + " for " + std::to_string(numel) + " elements");
    out[infer_at] = numel / known;
  } else if (known != numel) {
    throw std::invalid_argument(std::string(op) + ": shape " + shape_str(shape) + " does not hold " + std::to_string(numel) + " elements");
  }
  return out;
}

std::optional<Shape> view_strides(const Tensor& t, const Shape& new_shape) {
  const Shape& old_shape = t.shape();
  const Shape& old_strides = t.strides();
  Shape new_strides(new_shape.size());
  // Empty tensors and scalars have no layout to respect.
  if (t.numel() == 0 || old_shape.empty()) return contiguous_strides(new_shape);
  // Walk the old dims from the back in "chunks" that are contiguous with themselves; each chunk
  // must map onto a run of new dims with the same element count.
  int64_t view_d = int64_t(new_shape.size()) - 1;
  int64_t chunk_base_stride = old_strides.empty() ? 1 : old_strides.back();
  int64_t tensor_numel = 1, view_numel = 1;
  for (int64_t d = int64_t(old_shape.size()) - 1; d >= 0; --d) {
    tensor_numel *= old_shape[d];
    if (d == 0 || (old_shape[d - 1] != 1 && old_strides[d - 1] != tensor_numel * chunk_base_stride)) {
      while (view_d >= 0 && (view_numel < tensor_numel || new_shape[view_d] == 1)) {
        new_strides[view_d] = view_numel * chunk_base_stride;
        view_numel *= new_shape[view_d];
        --view_d;
      }
      if (view_numel != tensor_numel) return std::nullopt;
      if (d > 0) {
        chunk_base_stride = old_strides[d - 1];
        tensor_numel = 1;
        view_numel = 1;
      }
    }
  }
  if (view_d != -1) return std::nullopt;
  return new_strides;
}

Tensor reshape_view(const Tensor& t, const Shape& shape) {
  const Shape target = infer_shape(shape, t.numel(), "reshape");
  auto strides = view_strides(t, target);
  if (!strides) throw std::invalid_argument("reshape_view: a tensor of shape " + shape_str(t.shape()) + " with strides " + shape_str(t.strides()) + " cannot be viewed as " + shape_str(target) + " without a copy");
  return as_strided(t, target, *strides, t.offset());
}

Tensor permute(const Tensor& t, const std::vector<int64_t>& dims) {
  const int64_t n = t.dim();
  if (int64_t(dims.size()) != n) throw std::invalid_argument("permute: " + std::to_string(dims.size()) + " dims for a " + std::to_string(n) + "-d tensor");
  Shape shape(n), strides(n);
  std::vector<bool> seen(n, false);
  for (int64_t i = 0; i < n; ++i) {
    const int64_t d = wrap_dim(dims[i], n, "permute");
    if (seen[d]) throw std::invalid_argument("permute: dim " + std::to_string(d) + " repeated");
    seen[d] = true;
    shape[i] = t.shape()[d];
    strides[i] = t.strides()[d];
  }
  return as_strided(t, shape, strides, t.offset());
}

Tensor transpose(const Tensor& t, int64_t d0, int64_t d1) {
  std::vector<int64_t> dims(t.dim());
  for (int64_t i = 0; i < t.dim(); ++i) dims[i] = i;
  std::swap(dims[wrap_dim(d0, t.dim(), "transpose")], dims[wrap_dim(d1, t.dim(), "transpose")]);
  return permute(t, dims);
}

Tensor slice(const Tensor& t, int64_t dim, int64_t start, int64_t end, int64_t step) {
  dim = wrap_dim(dim, t.dim(), "slice");
  if (step <= 0) throw std::invalid_argument("slice: step must be positive");
  const int64_t n = t.shape()[dim];
  auto clampi = [n](int64_t i) { return std::clamp<int64_t>(i < 0 ? i + n : i, 0, n); };
  start = clampi(start);
  end = std::max(start, clampi(end));
  Shape shape = t.shape(), strides = t.strides();
  shape[dim] = (end - start + step - 1) / step;
  strides[dim] *= step;
  return as_strided(t, shape, strides, t.offset() + start * t.strides()[dim]);
}

Tensor narrow(const Tensor& t, int64_t dim, int64_t start, int64_t length) {
  dim = wrap_dim(dim, t.dim(), "narrow");
  if (start < 0 || length < 0 || start + length > t.shape()[dim])
    throw std::out_of_range("narrow: [" + std::to_string(start) + ", " + std::to_string(start + length) + ") outside dim " + std::to_string(dim) + " of size " + std::to_string(t.shape()[dim]));
  return slice(t, dim, start, start + length, 1);
}

Tensor select(const Tensor& t, int64_t dim, int64_t index) {
  dim = wrap_dim(dim, t.dim(), "select");
  const int64_t n = t.shape()[dim];
  if (index < -n || index >= n) throw std::out_of_range("select: index " + std::to_string(index) + " out of range for size " + std::to_string(n));
  if (index < 0) index += n;
  Shape shape = t.shape(), strides = t.strides();
  const int64_t off = t.offset() + index * strides[dim];
  shape.erase(shape.begin() + dim);
  strides.erase(strides.begin() + dim);
  return as_strided(t, shape, strides, off);
}

Tensor expand(const Tensor& t, const Shape& shape) {
  const int64_t nd = int64_t(shape.size()), td = t.dim();
  if (nd < td) throw std::invalid_argument("expand: cannot expand " + shape_str(t.shape()) + " to fewer dims " + shape_str(shape));
  Shape strides(nd, 0);
  for (int64_t i = 0; i < nd; ++i) {
    const int64_t j = i - (nd - td);  // matching dim of t, aligned from the right
    if (j < 0) continue;
    if (t.shape()[j] == shape[i]) strides[i] = t.strides()[j];
    else if (t.shape()[j] != 1) throw std::invalid_argument("expand: cannot expand " + shape_str(t.shape()) + " to " + shape_str(shape));
  }
  return as_strided(t, shape, strides, t.offset());
}

Tensor squeeze(const Tensor& t, int64_t dim) {
  dim = wrap_dim(dim, t.dim(), "squeeze");
  if (t.shape()[dim] != 1) return t;
  Shape shape = t.shape(), strides = t.strides();
  shape.erase(shape.begin() + dim);
  strides.erase(strides.begin() + dim);
  return as_strided(t, shape, strides, t.offset());
}

Tensor unsqueeze(const Tensor& t, int64_t dim) {
  dim = wrap_dim(dim, t.dim() + 1, "unsqueeze");
  Shape shape = t.shape(), strides = t.strides();
  const int64_t st = dim < t.dim() ? t.shape()[dim] * t.strides()[dim] : 1;
  shape.insert(shape.begin() + dim, 1);
  strides.insert(strides.begin() + dim, st);
  return as_strided(t, shape, strides, t.offset());
}

Shape broadcast_shapes(const Shape& a, const Shape& b, const char* op) {
  const size_t n = std::max(a.size(), b.size());
  Shape out(n);
  for (size_t i = 0; i < n; ++i) {
    const int64_t da = i < n - a.size() ? 1 : a[i - (n - a.size())];
    const int64_t db = i < n - b.size() ? 1 : b[i - (n - b.size())];
    if (da != db && da != 1 && db != 1)
      throw std::invalid_argument(std::string(op) + ": shapes " + shape_str(a) + " and " + shape_str(b) + " do not broadcast");
    out[i] = da == 1 ? db : da;
  }
  return out;
}

}  // namespace vigt::view

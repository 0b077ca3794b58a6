#pragma once
// Naive float64 reference implementations for the op tests: plain loops over plain vectors,
// written to be obviously right rather than fast, and sharing no code with the engine's kernels.
#include <cmath>
#include <functional>
#include <stdexcept>
#include <vector>

#include "tensor/tensor.h"

namespace vigt::ref {

struct Array {
  Shape shape;
  std::vector<double> v;  // row-major

  Array() = default;
  explicit Array(Shape s, double fill = 0.0) : shape(std::move(s)), v(size_t(shape_numel(shape)), fill) {}
  static Array of(const Tensor& t) { return Array{t.shape(), to_vector(t)}; }
  Array(Shape s, std::vector<double> values) : shape(std::move(s)), v(std::move(values)) {}
  Tensor tensor(DType dtype = DType::f64) const { return from_vector(v, shape, dtype); }

  int64_t numel() const { return int64_t(v.size()); }
  int64_t dim() const { return int64_t(shape.size()); }
  int64_t flat(const std::vector<int64_t>& idx) const {
    int64_t f = 0;
    for (size_t d = 0; d < shape.size(); ++d) f = f * shape[d] + idx[d];
    return f;
  }
  double& at(const std::vector<int64_t>& idx) { return v[flat(idx)]; }
  double at(const std::vector<int64_t>& idx) const { return v[flat(idx)]; }
  // Multi-index of flat position f.
  std::vector<int64_t> index(int64_t f) const {
    std::vector<int64_t> idx(shape.size());
    for (int64_t d = dim() - 1; d >= 0; --d) { idx[d] = f % shape[d]; f /= shape[d]; }
    return idx;
  }
};

inline Array map(const Array& a, const std::function<double(double)>& f) {
  Array out(a.shape);
  for (int64_t i = 0; i < a.numel(); ++i) out.v[i] = f(a.v[i]);
  return out;
}

// Broadcasting by index arithmetic (independent of the engine's stride-0 views).
inline double broadcast_at(const Array& a, const std::vector<int64_t>& out_idx) {
  const size_t lead = out_idx.size() - a.shape.size();
  int64_t f = 0;
  for (size_t d = 0; d < a.shape.size(); ++d) f = f * a.shape[d] + (a.shape[d] == 1 ? 0 : out_idx[lead + d]);
  return a.v[f];
}

inline Shape broadcast_shape(const Shape& a, const Shape& b) {
  const size_t n = std::max(a.size(), b.size());
  Shape out(n);
  for (size_t i = 0; i < n; ++i) {
    const int64_t da = i + a.size() < n ? 1 : a[i + a.size() - n];
    const int64_t db = i + b.size() < n ? 1 : b[i + b.size() - n];
    out[i] = std::max(da, db);
  }
  return out;
}

inline Array zip(const Array& a, const Array& b, const std::function<double(double, double)>& f) {
  Array out(broadcast_shape(a.shape, b.shape));
  for (int64_t i = 0; i < out.numel(); ++i) {
    const auto idx = out.index(i);
    out.v[i] = f(broadcast_at(a, idx), broadcast_at(b, idx));
  }
  return out;
}

// Reduction over `dims` (keepdim layout), with an arbitrary fold.
inline Array reduce(const Array& a, std::vector<int64_t> dims, double init, const std::function<double(double, double)>& f) {
  Shape s = a.shape;
  if (dims.empty()) for (int64_t d = 0; d < a.dim(); ++d) dims.push_back(d);
  for (int64_t& d : dims) { if (d < 0) d += a.dim(); s[d] = 1; }
  Array out(s, init);
  for (int64_t i = 0; i < a.numel(); ++i) {
    auto idx = a.index(i);
    for (int64_t d : dims) idx[d] = 0;
    double& o = out.at(idx);
    o = f(o, a.v[i]);
  }
  return out;
}

inline Array reshape(Array a, Shape s) { a.shape = std::move(s); return a; }

}  // namespace vigt::ref

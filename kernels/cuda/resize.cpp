// Resizing as two GEMMs with cached per-axis interpolation matrices; see resize.h.
#include "kernels/cuda/resize.h"

#include <map>
#include <mutex>
#include <optional>
#include <tuple>

#include "kernels/cuda/linalg.h"
#include "tensor/view.h"

namespace vigt::cuda {

namespace {

// Key: mode (0 bilinear, 1 bicubic, 2 antialiased bilinear), in, out, align_corners, scale, dtype.
using AxisKey = std::tuple<int, int64_t, int64_t, bool, std::optional<double>, DType>;

// The [out, in] matrix A of one axis: column i is the CPU resize of the unit impulse at i.
Tensor axis_matrix(int mode, const ResizeAxis& axis, DType dtype) {
  static std::mutex mutex;
  static std::map<AxisKey, Tensor>* cache = new std::map<AxisKey, Tensor>;  // never destroyed: device memory outlives statics
  const AxisKey key{mode, axis.in, axis.out, axis.align_corners, axis.scale_factor, dtype};
  std::lock_guard<std::mutex> lock(mutex);
  auto it = cache->find(key);
  if (it != cache->end()) return it->second;
  // planes [1, in, in, 1]: plane i holds the impulse at row i; the W axis (1 -> 1) is copied.
  Tensor eye = zeros({1, axis.in, axis.in, 1}, dtype);
  for (int64_t i = 0; i < axis.in; ++i) vigt::fill(view::select(view::select(view::select(view::select(eye, 0, 0), 0, i), 0, i), 0, 0), 1.0);
  Tensor resp = empty({1, axis.in, axis.out, 1}, dtype);  // resp[0, i, o, 0] = A[o, i]
  if (mode == 2) {
    cpu::resize_bilinear_antialias_forward(eye, axis.out, 1, resp);
  } else {
    const ResizeAxis unit{1, 1, false, std::nullopt};
    cpu::resize_forward(mode == 0 ? ResizeMode::bilinear : ResizeMode::bicubic, eye, axis, unit, resp);
  }
  Tensor a = to_device(view::transpose(view::reshape_view(resp, {axis.in, axis.out}), 0, 1), Device::cuda);  // [out, in], contiguous
  cache->emplace(key, a);
  return a;
}

void check(const char* op, const Tensor& x, const Tensor& out) {
  if (x.device() != Device::cuda || out.device() != Device::cuda) throw std::invalid_argument(std::string("kernels/cuda/resize.cpp: ") + op + ": cuda tensors expected");
  if (x.dim() != 4 || out.dim() != 4 || x.size(0) != out.size(0) || x.size(1) != out.size(1) || x.dtype() != out.dtype())
    throw std::invalid_argument(std::string("kernels/cuda/resize.cpp: ") + op + ": x " + shape_str(x.shape()) + " and out " + shape_str(out.shape()) +
                                " must be [N, C, ., .] of one dtype");
  if (!out.is_contiguous()) throw std::invalid_argument(std::string("kernels/cuda/resize.cpp: ") + op + ": out must be contiguous");
}

// out [N, C, Ho, Wo] = ay [Ho, H] x [N, C, H, W] ax^T, ax [Wo, W].
void apply_separable(const Tensor& x, const Tensor& ay, const Tensor& ax, const Tensor& out) {
  const int64_t n = x.size(0), c = x.size(1), h = x.size(2), ho = out.size(2), wo = out.size(3);
  Tensor t = empty({n, c, h, wo}, x.dtype(), Device::cuda);
  bmm(x, view::expand(view::transpose(ax, 0, 1), {n, c, ax.size(1), wo}), t, 0.0);  // the W pass first, as the CPU's antialias
  bmm(view::expand(ay, {n, c, ho, h}), t, out, 0.0);
}

}  // namespace

void resize_forward(ResizeMode mode, const Tensor& x, const ResizeAxis& ah, const ResizeAxis& aw, const Tensor& out) {
  check("resize_forward", x, out);
  if (x.size(2) != ah.in || x.size(3) != aw.in || out.size(2) != ah.out || out.size(3) != aw.out)
    throw std::invalid_argument("kernels/cuda/resize.cpp: resize_forward: shapes " + shape_str(x.shape()) + " -> " + shape_str(out.shape()) + " do not match the axes");
  if (out.numel() == 0) return;
  const int m = mode == ResizeMode::bilinear ? 0 : 1;
  apply_separable(x, axis_matrix(m, ah, x.dtype()), axis_matrix(m, aw, x.dtype()), out);
}

void resize_backward(ResizeMode mode, const Tensor& grad_out, const ResizeAxis& ah, const ResizeAxis& aw, const Tensor& grad_x) {
  check("resize_backward", grad_out, grad_x);
  if (grad_x.numel() == 0) return;
  const int m = mode == ResizeMode::bilinear ? 0 : 1;
  // grad_x = ay^T grad_out ax: the same product with the transposed matrices.
  apply_separable(grad_out, view::transpose(axis_matrix(m, ah, grad_out.dtype()), 0, 1), view::transpose(axis_matrix(m, aw, grad_out.dtype()), 0, 1), grad_x);
}

void resize_bilinear_antialias_forward(const Tensor& x, int64_t out_h, int64_t out_w, const Tensor& out) {
  check("resize_bilinear_antialias_forward", x, out);
  if (out.size(2) != out_h || out.size(3) != out_w) throw std::invalid_argument("kernels/cuda/resize.cpp: antialias: out shape " + shape_str(out.shape()));
  if (out.numel() == 0) return;
  apply_separable(x, axis_matrix(2, {x.size(2), out_h, false, std::nullopt}, x.dtype()), axis_matrix(2, {x.size(3), out_w, false, std::nullopt}, x.dtype()), out);
}

void resize_bilinear_antialias_backward(const Tensor& grad_out, const Tensor& grad_x) {
  check("resize_bilinear_antialias_backward", grad_out, grad_x);
  if (grad_x.numel() == 0) return;
  const Tensor ay = axis_matrix(2, {grad_x.size(2), grad_out.size(2), false, std::nullopt}, grad_out.dtype());
  const Tensor ax = axis_matrix(2, {grad_x.size(3), grad_out.size(3), false, std::nullopt}, grad_out.dtype());
  apply_separable(grad_out, view::transpose(ay, 0, 1), view::transpose(ax, 0, 1), grad_x);
}

}  // namespace vigt::cuda

// Index kernels: see index.h. Gathers (index_select, gather) run one thread per output element;
// the adding kernels one thread per line (see the determinism argument in index.h).
#include "kernels/cpu/index.h"
#include "kernels/cuda/index.h"
#include "kernels/cuda/launch.cuh"
#include "tensor/view.h"

namespace vigt::cuda {

namespace {

using detail::RowIndexer;
using detail::StridedIndexer;

[[noreturn]] void fail(const std::string& what) { throw std::invalid_argument("kernels/cuda/index.cu: " + what); }

void check_dtypes(const char* op, const Tensor& a, const Tensor& b, const Tensor& idx) {
  detail::require_cuda(op, {&a, &b, &idx});
  if (a.dtype() != b.dtype()) fail(std::string(op) + ": dtypes " + dtype_name(a.dtype()) + " and " + dtype_name(b.dtype()) + " differ");
  if (idx.dtype() != DType::i64) fail(std::string(op) + ": index must be i64, got " + dtype_name(idx.dtype()));
}

void check_all_but(const char* op, const Tensor& a, const Tensor& b, int64_t dim) {
  bool ok = a.dim() == b.dim() && dim >= 0 && dim < a.dim();
  for (int64_t d = 0; ok && d < a.dim(); ++d) ok = d == dim || a.shape()[d] == b.shape()[d];
  if (!ok) fail(std::string(op) + ": shapes " + shape_str(a.shape()) + " and " + shape_str(b.shape()) + " must agree except in dim " + std::to_string(dim));
}

void check_within(const char* op, const Tensor& idx, const Tensor& t, int64_t dim, bool except_dim, const char* what) {
  bool ok = idx.dim() == t.dim() && dim >= 0 && dim < t.dim();
  for (int64_t d = 0; ok && d < t.dim(); ++d) ok = (except_dim && d == dim) || idx.shape()[d] <= t.shape()[d];
  if (!ok) fail(std::string(op) + ": index " + shape_str(idx.shape()) + " does not fit " + what + " " + shape_str(t.shape()) + " (dim " + std::to_string(dim) + ")");
}

// Every arithmetic dtype (the gathers copy any element).
#define VIGT_CUDA_INDEX_DISPATCH_ALL(dtype, op_name, ...)                                        \
  [&] {                                                                                          \
    switch (dtype) {                                                                             \
      case ::vigt::DType::f32: { using scalar_t = float; return __VA_ARGS__(); }                 \
      case ::vigt::DType::f64: { using scalar_t = double; return __VA_ARGS__(); }                \
      case ::vigt::DType::i32: { using scalar_t = int32_t; return __VA_ARGS__(); }               \
      case ::vigt::DType::i64: { using scalar_t = int64_t; return __VA_ARGS__(); }               \
      case ::vigt::DType::u8: { using scalar_t = uint8_t; return __VA_ARGS__(); }                \
      default: fail(std::string(op_name) + ": unsupported dtype " + ::vigt::dtype_name(dtype));  \
    }                                                                                            \
  }()

// One thread per line: body(offsets of the line, j) for j = 0 .. len-1 in order.
template <int N, typename F>
__global__ void lines_kernel(RowIndexer<N> p, F f) {
  for (int64_t r = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; r < p.rows; r += int64_t(gridDim.x) * blockDim.x) {
    int64_t off[N];
    p.offsets(r, off);
    for (int64_t j = 0; j < p.len; ++j) f(off, j);
  }
}

template <int N, typename F>
void launch_lines(const RowIndexer<N>& p, const char* op, F f) {
  if (p.rows == 0 || p.len == 0) return;
  lines_kernel<N><<<detail::grid_for(p.rows), detail::kThreads>>>(p, f);
  detail::check_launch(op);
}

}  // namespace

void check_indices(const Tensor& idx, int64_t bound, const char* op) {
  if (idx.dtype() != DType::i64) throw std::invalid_argument(std::string(op) + ": index must be i64, got " + dtype_name(idx.dtype()));
  cpu::check_indices(to_device(idx, Device::cpu), bound, op);
}

void index_select(const Tensor& x, int64_t dim, const Tensor& idx, const Tensor& out) {
  check_dtypes("index_select", x, out, idx);
  check_all_but("index_select", x, out, dim);
  if (idx.dim() != 1 || idx.shape()[0] != out.shape()[dim]) fail("index_select: index " + shape_str(idx.shape()) + " must be 1-D of out's size in dim " + std::to_string(dim));
  // out[pos] = x[pos with coordinate dim replaced by idx[pos_dim]]: index j of dim runs along with the others.
  Shape x_strides = x.strides();
  x_strides[dim] = 0;  // the x offset along dim comes from the index
  Shape idx_strides(out.dim(), 0);
  idx_strides[dim] = idx.strides()[0];
  const int64_t sx = x.strides()[dim];
  VIGT_CUDA_INDEX_DISPATCH_ALL(x.dtype(), "index_select", [&] {
    const scalar_t* xp = x.data<scalar_t>();
    scalar_t* op = out.data<scalar_t>();
    const int64_t* ip = idx.data<int64_t>();
    detail::launch_strided<3>(out.shape(), {&out.strides(), &x_strides, &idx_strides}, "index_select",
                              [xp, op, ip, sx] __device__(const int64_t(&off)[3]) { op[off[0]] = xp[off[1] + ip[off[2]] * sx]; });
  });
}

void index_add(const Tensor& target, int64_t dim, const Tensor& idx, const Tensor& src) {
  check_dtypes("index_add", target, src, idx);
  check_all_but("index_add", target, src, dim);
  if (idx.dim() != 1 || idx.shape()[0] != src.shape()[dim]) fail("index_add: index " + shape_str(idx.shape()) + " must be 1-D of src's size in dim " + std::to_string(dim));
  VIGT_CUDA_DISPATCH_FLOATING(target.dtype(), "index_add", [&] {
    const auto p = detail::make_row_indexer<2>(src.shape(), dim, {&src.strides(), &target.strides()}, "index_add");
    const scalar_t* sp = src.data<scalar_t>();
    scalar_t* tp = target.data<scalar_t>();
    const int64_t* ip = idx.data<int64_t>();
    const int64_t si = idx.strides()[0], ss = p.step[0], st = target.strides()[dim];
    launch_lines<2>(p, "index_add", [sp, tp, ip, si, ss, st] __device__(const int64_t(&off)[2], int64_t j) {
      tp[off[1] + ip[j * si] * st] += sp[off[0] + j * ss];
    });
  });
}

void gather(const Tensor& x, int64_t dim, const Tensor& idx, const Tensor& out) {
  check_dtypes("gather", x, out, idx);
  check_within("gather", idx, x, dim, true, "x");
  if (out.shape() != idx.shape()) fail("gather: out " + shape_str(out.shape()) + " must have the index's shape " + shape_str(idx.shape()));
  Shape x_strides = x.strides();
  x_strides[dim] = 0;
  const int64_t sx = x.strides()[dim];
  VIGT_CUDA_INDEX_DISPATCH_ALL(x.dtype(), "gather", [&] {
    const scalar_t* xp = x.data<scalar_t>();
    scalar_t* op = out.data<scalar_t>();
    const int64_t* ip = idx.data<int64_t>();
    detail::launch_strided<3>(idx.shape(), {&out.strides(), &idx.strides(), &x_strides}, "gather",
                              [xp, op, ip, sx] __device__(const int64_t(&off)[3]) { op[off[0]] = xp[off[2] + ip[off[1]] * sx]; });
  });
}

void scatter_add(const Tensor& target, int64_t dim, const Tensor& idx, const Tensor& src) {
  check_dtypes("scatter_add", target, src, idx);
  check_within("scatter_add", idx, target, dim, true, "target");
  check_within("scatter_add", idx, src, dim, false, "src");
  const Tensor src_part = view::as_strided(src, idx.shape(), src.strides(), src.offset());
  VIGT_CUDA_DISPATCH_FLOATING(target.dtype(), "scatter_add", [&] {
    const auto p = detail::make_row_indexer<3>(idx.shape(), dim, {&src_part.strides(), &idx.strides(), &target.strides()}, "scatter_add");
    const scalar_t* sp = src_part.data<scalar_t>();
    scalar_t* tp = target.data<scalar_t>();
    const int64_t* ip = idx.data<int64_t>();
    const int64_t ss = p.step[0], si = p.step[1], st = target.strides()[dim];
    launch_lines<3>(p, "scatter_add", [sp, tp, ip, ss, si, st] __device__(const int64_t(&off)[3], int64_t j) {
      tp[off[2] + ip[off[1] + j * si] * st] += sp[off[0] + j * ss];
    });
  });
}

}  // namespace vigt::cuda

// Index kernels; the line decomposition and the determinism argument are in index.h.
//
// Lines are handled in blocks of kLineBlock: for each j along `dim`, the block's lines are walked
// innermost. When `dim` is not the fastest dim (index_select over rows of a [N, C] table), the
// block's lines are neighbours in memory, so each j touches one short contiguous run instead of
// striding through the whole tensor once per line. A target element's adds still arrive in j order.
#include "kernels/cpu/index.h"

#include <algorithm>

#include "kernels/cpu/row_loop.h"
#include "tensor/view.h"

namespace vigt::cpu {

namespace {

constexpr int64_t kLineBlock = 64;

[[noreturn]] void fail(const std::string& what) { throw std::invalid_argument("kernels/cpu/index.cpp: " + what); }

// body(offsets of one line, j) for every line and every j < plan.len; blocks of lines over threads.
template <size_t N, typename Body>
void for_lines(const RowPlan<N>& plan, Body&& body) {
  const int64_t blocks = (plan.rows + kLineBlock - 1) / kLineBlock;
  parallel_rows(blocks, kLineBlock * plan.len, [&](int64_t blk) {
    const int64_t r0 = blk * kLineBlock, r1 = std::min(plan.rows, r0 + kLineBlock);
    std::array<std::array<int64_t, N>, kLineBlock> off;
    for (int64_t r = r0; r < r1; ++r) off[r - r0] = plan.offsets(r);
    for (int64_t j = 0; j < plan.len; ++j)
      for (int64_t r = r0; r < r1; ++r) body(off[r - r0], j);
  });
}

void check_dtypes(const char* op, const Tensor& a, const Tensor& b, const Tensor& idx) {
  if (a.dtype() != b.dtype()) fail(std::string(op) + ": dtypes " + dtype_name(a.dtype()) + " and " + dtype_name(b.dtype()) + " differ");
  if (idx.dtype() != DType::i64) fail(std::string(op) + ": index must be i64, got " + dtype_name(idx.dtype()));
}

// Every dim but `dim` equal in a and b (index_select's operand pair).
void check_all_but(const char* op, const Tensor& a, const Tensor& b, int64_t dim) {
  bool ok = a.dim() == b.dim() && dim >= 0 && dim < a.dim();
  for (int64_t d = 0; ok && d < a.dim(); ++d) ok = d == dim || a.shape()[d] == b.shape()[d];
  if (!ok) fail(std::string(op) + ": shapes " + shape_str(a.shape()) + " and " + shape_str(b.shape()) + " must agree except in dim " + std::to_string(dim));
}

// idx.size(d) <= t.size(d) for every d (except `dim` when except_dim) - torch's gather/scatter rule.
void check_within(const char* op, const Tensor& idx, const Tensor& t, int64_t dim, bool except_dim, const char* what) {
  bool ok = idx.dim() == t.dim() && dim >= 0 && dim < t.dim();
  for (int64_t d = 0; ok && d < t.dim(); ++d) ok = (except_dim && d == dim) || idx.shape()[d] <= t.shape()[d];
  if (!ok) fail(std::string(op) + ": index " + shape_str(idx.shape()) + " does not fit " + what + " " + shape_str(t.shape()) + " (dim " + std::to_string(dim) + ")");
}

// A view of t over `shape` (t's strides, same rank): the part of t that idx's positions address.
Tensor leading_part(const Tensor& t, const Shape& shape) { return view::as_strided(t, shape, t.strides(), t.offset()); }

}  // namespace

void check_indices(const Tensor& idx, int64_t bound, const char* op) {
  if (idx.dtype() != DType::i64) throw std::invalid_argument(std::string(op) + ": index must be i64, got " + dtype_name(idx.dtype()));
  // Serial and first-offender: a throw must not happen inside an OpenMP region.
  const int64_t* base = idx.data<int64_t>();
  const int64_t n = idx.numel(), nd = idx.dim();
  std::vector<int64_t> pos(size_t(std::max<int64_t>(nd, 1)), 0);
  for (int64_t f = 0; f < n; ++f) {
    int64_t off = 0;
    for (int64_t d = 0; d < nd; ++d) off += pos[d] * idx.strides()[d];
    const int64_t v = base[off];
    if (v < 0 || v >= bound)
      throw std::out_of_range(std::string(op) + ": index " + std::to_string(v) + " is out of bounds for a dim of size " + std::to_string(bound) +
                              " (at position " + shape_str(Shape(pos.begin(), pos.begin() + nd)) + " of the index)");
    for (int64_t d = nd - 1; d >= 0; --d) {
      if (++pos[d] < idx.shape()[d]) break;
      pos[d] = 0;
    }
  }
}

void index_select(const Tensor& x, int64_t dim, const Tensor& idx, const Tensor& out) {
  check_dtypes("index_select", x, out, idx);
  check_all_but("index_select", x, out, dim);
  if (idx.dim() != 1 || idx.shape()[0] != out.shape()[dim]) fail("index_select: index " + shape_str(idx.shape()) + " must be 1-D of out's size in dim " + std::to_string(dim));
  VIGT_DISPATCH_ALL(x.dtype(), "index_select", [&] {
    const auto plan = make_row_plan<2>(out.shape(), dim, {&out.strides(), &x.strides()}, "index_select");
    const scalar_t* xp = x.data<scalar_t>();
    scalar_t* op = out.data<scalar_t>();
    const int64_t* ip = idx.data<int64_t>();
    const int64_t si = idx.strides()[0], so = plan.step[0], sx = x.strides()[dim];
    for_lines(plan, [&](const std::array<int64_t, 2>& off, int64_t j) { op[off[0] + j * so] = xp[off[1] + ip[j * si] * sx]; });
  });
}

void index_add(const Tensor& target, int64_t dim, const Tensor& idx, const Tensor& src) {
  check_dtypes("index_add", target, src, idx);
  check_all_but("index_add", target, src, dim);
  if (idx.dim() != 1 || idx.shape()[0] != src.shape()[dim]) fail("index_add: index " + shape_str(idx.shape()) + " must be 1-D of src's size in dim " + std::to_string(dim));
  VIGT_DISPATCH_FLOATING(target.dtype(), "index_add", [&] {
    const auto plan = make_row_plan<2>(src.shape(), dim, {&src.strides(), &target.strides()}, "index_add");
    const scalar_t* sp = src.data<scalar_t>();
    scalar_t* tp = target.data<scalar_t>();
    const int64_t* ip = idx.data<int64_t>();
    const int64_t si = idx.strides()[0], ss = plan.step[0], st = target.strides()[dim];
    for_lines(plan, [&](const std::array<int64_t, 2>& off, int64_t j) { tp[off[1] + ip[j * si] * st] += sp[off[0] + j * ss]; });
  });
}

void gather(const Tensor& x, int64_t dim, const Tensor& idx, const Tensor& out) {
  check_dtypes("gather", x, out, idx);
  check_within("gather", idx, x, dim, true, "x");
  if (out.shape() != idx.shape()) fail("gather: out " + shape_str(out.shape()) + " must have the index's shape " + shape_str(idx.shape()));
  VIGT_DISPATCH_ALL(x.dtype(), "gather", [&] {
    const auto plan = make_row_plan<3>(idx.shape(), dim,
                                       {&out.strides(), &idx.strides(), &x.strides()}, "gather");
    const scalar_t* xp = x.data<scalar_t>();
    scalar_t* op = out.data<scalar_t>();
    const int64_t* ip = idx.data<int64_t>();
    const int64_t so = plan.step[0], si = plan.step[1], sx = x.strides()[dim];
    for_lines(plan, [&](const std::array<int64_t, 3>& off, int64_t j) { op[off[0] + j * so] = xp[off[2] + ip[off[1] + j * si] * sx]; });
  });
}

void scatter_add(const Tensor& target, int64_t dim, const Tensor& idx, const Tensor& src) {
  check_dtypes("scatter_add", target, src, idx);
  check_within("scatter_add", idx, target, dim, true, "target");
  check_within("scatter_add", idx, src, dim, false, "src");
  const Tensor src_part = leading_part(src, idx.shape());
  VIGT_DISPATCH_FLOATING(target.dtype(), "scatter_add", [&] {
    const auto plan = make_row_plan<3>(idx.shape(), dim,
                                       {&src_part.strides(), &idx.strides(), &target.strides()}, "scatter_add");
    const scalar_t* sp = src_part.data<scalar_t>();
    scalar_t* tp = target.data<scalar_t>();
    const int64_t* ip = idx.data<int64_t>();
    const int64_t ss = plan.step[0], si = plan.step[1], st = target.strides()[dim];
    for_lines(plan, [&](const std::array<int64_t, 3>& off, int64_t j) { tp[off[2] + ip[off[1] + j * si] * st] += sp[off[0] + j * ss]; });
  });
}

}  // namespace vigt::cpu

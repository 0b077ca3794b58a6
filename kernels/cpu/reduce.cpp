#include "kernels/cpu/reduce.h"

#include <omp.h>

#include <algorithm>
#include <limits>

#include "tensor/view.h"

namespace vigt::cpu {

namespace {

template <typename T, typename Acc>
void reduce_typed(ReduceOp op, const Tensor& x, const std::vector<bool>& reduced, const Tensor& out) {
  // Kept dims index the output; reduced dims are walked for each output element.
  Shape kept_shape, kept_x_strides, kept_out_strides, red_shape, red_strides;
  for (int64_t d = 0; d < x.dim(); ++d) {
    if (reduced[d]) {
      if (x.shape()[d] != 1) { red_shape.push_back(x.shape()[d]); red_strides.push_back(x.strides()[d]); }
    } else {
      kept_shape.push_back(x.shape()[d]);
      kept_x_strides.push_back(x.strides()[d]);
      kept_out_strides.push_back(out.strides()[d]);
    }
  }
  // Innermost reduced dim last; merge nothing here - the shapes are small lists.
  const int64_t n_out = shape_numel(kept_shape), n_red = shape_numel(red_shape);
  const int64_t nr = int64_t(red_shape.size()), nk = int64_t(kept_shape.size());
  const T* xp = x.data<T>();
  T* op_ = out.data<T>();
  const Acc init = op == ReduceOp::sum ? Acc(0) : (op == ReduceOp::max ? -std::numeric_limits<Acc>::infinity() : std::numeric_limits<Acc>::infinity());

  auto reduce_one = [&](int64_t o) {
    int64_t xoff = 0, ooff = 0, rest = o;
    for (int64_t d = nk - 1; d >= 0; --d) {
      const int64_t i = rest % kept_shape[d];
      rest /= kept_shape[d];
      xoff += i * kept_x_strides[d];
      ooff += i * kept_out_strides[d];
    }
    Acc acc = init;
    bool nan = false;
    if (nr == 0) {
      acc = Acc(xp[xoff]);
    } else {
      std::vector<int64_t> idx(nr, 0);
      const int64_t inner = red_shape[nr - 1], inner_stride = red_strides[nr - 1];
      for (int64_t done = 0; done < n_red; done += inner) {
        int64_t off = xoff;
        for (int64_t d = 0; d < nr - 1; ++d) off += idx[d] * red_strides[d];
        const T* p = xp + off;
        if (op == ReduceOp::sum) {
          for (int64_t i = 0; i < inner; ++i) acc += Acc(p[i * inner_stride]);
        } else {
          for (int64_t i = 0; i < inner; ++i) {
            const Acc v = Acc(p[i * inner_stride]);
            nan = nan || v != v;
            acc = op == ReduceOp::max ? std::max(acc, v) : std::min(acc, v);
          }
        }
        for (int64_t d = nr - 2; d >= 0; --d) {
          if (++idx[d] < red_shape[d]) break;
          idx[d] = 0;
        }
      }
    }
    op_[ooff] = nan ? std::numeric_limits<T>::quiet_NaN() : T(acc);
  };

  if (n_out * std::max<int64_t>(n_red, 1) >= 32768 && n_out > 1 && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
    for (int64_t o = 0; o < n_out; ++o) reduce_one(o);
  } else {
    for (int64_t o = 0; o < n_out; ++o) reduce_one(o);
  }
}

}  // namespace

void reduce(ReduceOp op, const Tensor& x, const std::vector<int64_t>& dims, const Tensor& out) {
  std::vector<bool> reduced(x.dim(), false);
  for (int64_t d : dims) reduced[wrap_dim(d, x.dim(), "reduce")] = true;
  Shape expected = x.shape();
  for (int64_t d = 0; d < x.dim(); ++d)
    if (reduced[d]) expected[d] = 1;
  if (out.shape() != expected)
    throw std::invalid_argument("reduce: output shape " + shape_str(out.shape()) + ", expected " + shape_str(expected));
  if (x.numel() == 0 && op != ReduceOp::sum) throw std::invalid_argument("reduce: max/min of an empty tensor");
  VIGT_DISPATCH_FLOATING(x.dtype(), "reduce", [&] {
    using Acc = double;
    reduce_typed<scalar_t, Acc>(op, x, reduced, out);
  });
}

namespace {
template <typename T>
double sum_of_squares_typed(const T* p, int64_t n) {
  // Fixed-size blocks summed in block order: the same result at any thread count.
  constexpr int64_t kBlock = 4096;
  const int64_t blocks = (n + kBlock - 1) / kBlock;
  std::vector<double> partial(size_t(blocks), 0.0);
#pragma omp parallel for schedule(static) if (n > 262144)
  for (int64_t b = 0; b < blocks; ++b) {
    // Eight interleaved sums (lane j takes elements j, j + 8, ...), added in a fixed tree at the end:
    // one serial chain of double adds ran at ~4 cycles an element, the gradient norm's whole cost.
    // The same order on every ISA and thread count.
    double lane[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    const int64_t begin = b * kBlock, end = std::min(n, begin + kBlock);
    int64_t i = begin;
    for (; i + 8 <= end; i += 8)
      for (int j = 0; j < 8; ++j) lane[j] += double(p[i + j]) * double(p[i + j]);
    for (int j = 0; i < end; ++i, ++j) lane[j] += double(p[i]) * double(p[i]);
    partial[size_t(b)] = ((lane[0] + lane[4]) + (lane[2] + lane[6])) + ((lane[1] + lane[5]) + (lane[3] + lane[7]));
  }
  double total = 0;
  for (double s : partial) total += s;
  return total;
}
}  // namespace

double sum_of_squares(const Tensor& x) {
  Tensor c = contiguous_copy(x);
  return VIGT_DISPATCH_FLOATING(c.dtype(), "sum_of_squares", [&] { return sum_of_squares_typed(c.data<scalar_t>(), c.numel()); });
}

}  // namespace vigt::cpu

#pragma once
// Row loops for kernels that work on whole lines along one dim (softmax, layer_norm, gather, ...).
//
// A "row" is every element of `shape` that shares all coordinates but `dim`: for softmax over the
// last dim of [B, L, C] there are B*L rows of length C. Each of N operands (all of `shape`, any
// strides, 0 for broadcast) has a base offset per row plus one stride along the row.
//
// Rows are independent, so splitting them over OpenMP threads gives bitwise the same result at
// any thread count as long as each row is computed by one thread in a fixed order - which every
// kernel using this header does.
#include <omp.h>

#include <array>
#include <cstdint>

#include "tensor/tensor.h"

namespace vigt::cpu {

inline constexpr int kMaxRowDims = 16;  // more dims than any tensor of this engine

template <size_t N>
struct RowPlan {
  int64_t rows = 0;                        // number of rows
  int64_t len = 0;                         // length of each row (shape[dim])
  std::array<int64_t, N> step{};           // stride along the row, per operand
  int nd = 0;                              // number of outer dims (dims other than `dim`)
  std::array<int64_t, kMaxRowDims> outer_shape{};
  std::array<std::array<int64_t, kMaxRowDims>, N> outer_strides{};

  // Base offsets (in elements) of row r for each operand; r counts rows in row-major order of the
  // outer dims, so a contiguous [rows] side tensor (mean, rstd) is indexed by r directly.
  std::array<int64_t, N> offsets(int64_t r) const {
    std::array<int64_t, N> off{};
    for (int d = nd - 1; d >= 0; --d) {
      const int64_t i = r % outer_shape[d];
      r /= outer_shape[d];
      for (size_t k = 0; k < N; ++k) off[k] += i * outer_strides[k][d];
    }
    return off;
  }
};

// shape: the common iteration shape; dim: the row dim (already wrapped); strides[k]: operand k's
// strides (same rank as shape). Throws naming `op` when the tensor has more than kMaxRowDims dims.
template <size_t N>
RowPlan<N> make_row_plan(const Shape& shape, int64_t dim, const std::array<const Shape*, N>& strides, const char* op) {
  if (shape.size() > size_t(kMaxRowDims))
    throw std::invalid_argument(std::string(op) + ": at most " + std::to_string(kMaxRowDims) + " dims supported, got " + shape_str(shape));
  RowPlan<N> p;
  p.len = shape.empty() ? 1 : shape[dim];
  p.rows = 1;
  for (int64_t d = 0; d < int64_t(shape.size()); ++d) {
    if (d == dim) {
      for (size_t k = 0; k < N; ++k) p.step[k] = (*strides[k])[d];
      continue;
    }
    p.outer_shape[p.nd] = shape[d];
    for (size_t k = 0; k < N; ++k) p.outer_strides[k][p.nd] = (*strides[k])[d];
    p.rows *= shape[d];
    ++p.nd;
  }
  return p;
}

// Runs body(r) for r in [0, rows); threads split the rows when rows * work_per_row is large
// (below ~32k element-operations a thread team costs more than it saves).
template <typename Body>
void parallel_rows(int64_t rows, int64_t work_per_row, Body&& body) {
  if (rows > 1 && rows * work_per_row >= 32768 && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
    for (int64_t r = 0; r < rows; ++r) body(r);
  } else {
    for (int64_t r = 0; r < rows; ++r) body(r);
  }
}

}  // namespace vigt::cpu

#pragma once
// for_each_strided: the one loop nest every elementwise kernel, copy and cast runs on.
//
// N operands share one iteration shape; each has its own strides (in elements, 0 for a broadcast
// dim). Dims that are laid out back to back in every operand are merged first, so a contiguous
// tensor of any rank becomes one flat loop, and a transposed one keeps only the dims it needs.
// The innermost dim is handed to `body` as a run:
//     body(std::array<T*...> pointers, int64_t count, std::array<int64_t, N> inner_strides)
// Outer iterations are split over OpenMP threads when the work is large; each element is written
// by exactly one iteration, so the result does not depend on the thread count.
#include <omp.h>

#include <algorithm>
#include <array>
#include <tuple>
#include <utility>
#include <cstdint>
#include <vector>

#include "tensor/tensor.h"

namespace vigt {

template <size_t N>
struct StridedPlan {
  Shape shape;                           // merged iteration shape (outermost first)
  std::array<Shape, N> strides;          // per operand, same rank as shape
};

template <size_t N>
StridedPlan<N> make_strided_plan(const Shape& shape, const std::array<const Shape*, N>& strides) {
  StridedPlan<N> plan;
  // Drop size-1 dims (their stride never matters), then merge mergeable neighbours.
  for (size_t d = 0; d < shape.size(); ++d) {
    if (shape[d] == 1) continue;
    bool merge = !plan.shape.empty();
    for (size_t k = 0; k < N && merge; ++k)
      merge = plan.strides[k].back() == (*strides[k])[d] * shape[d];
    if (merge) {
      plan.shape.back() *= shape[d];
      for (size_t k = 0; k < N; ++k) plan.strides[k].back() = (*strides[k])[d];
    } else {
      plan.shape.push_back(shape[d]);
      for (size_t k = 0; k < N; ++k) plan.strides[k].push_back((*strides[k])[d]);
    }
  }
  if (plan.shape.empty()) {  // a scalar, or all dims of size 1: one element
    plan.shape.push_back(1);
    for (size_t k = 0; k < N; ++k) plan.strides[k].push_back(0);
  }
  return plan;
}

// Below this many elements the loop runs on the calling thread: forking the team costs ~1-5 us.
inline constexpr int64_t kParallelGrain = 32768;

template <typename... T, typename Body>
void for_each_strided(const Shape& shape, std::array<const Shape*, sizeof...(T)> strides,
                      std::tuple<T*...> bases, Body&& body) {
  constexpr size_t N = sizeof...(T);
  const int64_t total = shape_numel(shape);
  if (total == 0) return;
  StridedPlan<N> plan = make_strided_plan<N>(shape, strides);
  const int64_t nd = int64_t(plan.shape.size());
  const int64_t inner = plan.shape[nd - 1];
  const int64_t outer = total / inner;
  std::array<int64_t, N> inner_strides;
  for (size_t k = 0; k < N; ++k) inner_strides[k] = plan.strides[k][nd - 1];

  auto run_range = [&](int64_t begin, int64_t end) {
    // Decompose `begin` into an index over the outer dims once, then step it like an odometer.
    std::vector<int64_t> idx(nd > 1 ? nd - 1 : 1, 0);
    int64_t rest = begin;
    for (int64_t d = nd - 2; d >= 0; --d) {
      idx[d] = rest % plan.shape[d];
      rest /= plan.shape[d];
    }
    for (int64_t o = begin; o < end; ++o) {
      auto ptrs = [&]<size_t... K>(std::index_sequence<K...>) {
        return std::tuple<T*...>{[&] {
          int64_t off = 0;
          for (int64_t d = 0; d < nd - 1; ++d) off += idx[d] * plan.strides[K][d];
          return std::get<K>(bases) + off;
        }()...};
      }(std::index_sequence_for<T...>{});
      body(ptrs, inner, inner_strides);
      for (int64_t d = nd - 2; d >= 0; --d) {
        if (++idx[d] < plan.shape[d]) break;
        idx[d] = 0;
      }
    }
  };

  if (total < kParallelGrain || omp_in_parallel()) {
    run_range(0, outer);
    return;
  }
  if (outer == 1) {  // one long run (a contiguous tensor): split the run itself
#pragma omp parallel
    {
      const int64_t nt = omp_get_num_threads(), t = omp_get_thread_num();
      const int64_t chunk = (inner + nt - 1) / nt;
      const int64_t b = std::min(inner, t * chunk), e = std::min(inner, b + chunk);
      if (b < e) {
        auto ptrs = [&]<size_t... K>(std::index_sequence<K...>) {
          return std::tuple<T*...>{(std::get<K>(bases) + b * inner_strides[K])...};
        }(std::index_sequence_for<T...>{});
        body(ptrs, e - b, inner_strides);
      }
    }
    return;
  }
#pragma omp parallel
  {
    const int64_t nt = omp_get_num_threads(), t = omp_get_thread_num();
    const int64_t chunk = (outer + nt - 1) / nt;
    const int64_t b = std::min(outer, t * chunk), e = std::min(outer, b + chunk);
    if (b < e) run_range(b, e);
  }
}

}  // namespace vigt

#pragma once
// The AVX-512 body of the AdamW update (adamw.cpp dispatches to it when active_isa() is avx512).
#include <cstdint>

namespace vigt::cpu::adamw_detail {

// The float constants of one step, already rounded as adamw.h describes.
struct AdamWConstants {
  float decay, b1, one_minus_b1, b2, one_minus_b2, neg_step_size, bc2_sqrt, eps;
};

// Elements [0, n) of p, m, v updated in place from g: the same float operations, in the same order and
// with the same roundings, as the portable loop in adamw.cpp (IEEE mul, add, div and sqrt are correctly
// rounded in every lane, and nothing is contracted into an FMA), so the results are bitwise equal.
void update_avx512(const AdamWConstants& c, float* p, const float* g, float* m, float* v, int64_t n);

}  // namespace vigt::cpu::adamw_detail

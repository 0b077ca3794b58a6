#pragma once
// The op-test harness: one declarative OpCase per (op, configuration), and four checks run on it.
//
//   VIGT_OP_TEST("add", add_cases)  // add_cases() returns std::vector<OpCase>
//
// registers the CTest tests op/add/forward, op/add/gradcheck, op/add/noncontiguous and op/add/cuda:
//  - forward: the op in f32 against a naive f64 reference on the same (f32-representable) inputs,
//    within the case's argued tolerance;
//  - gradcheck: in f64, the backward pass against central differences (eps 1e-6, rtol 1e-3,
//    atol 1e-5, PyTorch's defaults) of L = sum(out * w) for a random w;
//  - noncontiguous: every input handed over as a strided, transposed view of a larger buffer
//    instead: outputs and gradients must agree with the contiguous run;
//  - cuda (check_cuda_parity, CTest op/<id>/cuda): the same case with every input moved to the GPU,
//    against the CPU run on the same inputs: the f32 and f64 forwards, and the f64 gradients of
//    L = sum(out * w); then again in f64 with every device input a strided, transposed view. An op without a CUDA kernel fails here, naming itself (ops never fall back
//    to the CPU silently). Without a GPU, or in a build without CUDA, it says it skipped and passes.
#include <doctest/doctest.h>

#include <functional>
#include <string>
#include <vector>

#include "tensor/tensor.h"

namespace vigt::test {

struct InputSpec {
  Shape shape;
  double lo = -1.0, hi = 1.0;  // uniform range of the random values (keep away from kinks/poles)
  bool grad = true;            // gradcheck this input
  Tensor fixed;                // used as given (indices, masks, hand-picked values); never perturbed
  // Draws values on a grid of `quantum` (e.g. 1/8) so ties and exact comparisons are reproducible.
  double quantum = 0.0;
};

using OpFn = std::function<Tensor(const std::vector<Tensor>&)>;
// A float64 reference: receives the inputs as f64 tensors (read them with ref::Array::of) and
// returns an f64 tensor of the op's output.
using RefFn = std::function<Tensor(const std::vector<Tensor>&)>;

struct OpCase {
  std::string name;  // "add/broadcast [3,1,4]+[2,1]"
  std::vector<InputSpec> inputs;
  OpFn op;
  RefFn reference;
  // f32 forward vs the f64 reference: |y32 - yref| <= atol + rtol * |yref|. Argue the numbers
  // where the case is declared (e.g. rtol = a few f32 epsilons times the accumulation length).
  double rtol = 1e-5, atol = 1e-6;
  bool gradcheck = true;
  double gc_eps = 1e-6, gc_rtol = 1e-3, gc_atol = 1e-5;
  bool noncontiguous = true;
  uint64_t seed = 0;  // 0: derived from the name
};

// Random (or fixed) inputs for a case, in `dtype`; inputs with grad=true get requires_grad when `with_grad`.
std::vector<Tensor> make_inputs(const OpCase& c, DType dtype, bool with_grad);

void check_forward(const OpCase& c);
void check_gradcheck(const OpCase& c);
void check_noncontiguous(const OpCase& c);
// Runs the case on CUDA and compares with the CPU (doctest CHECKs); returns false (after a doctest
// MESSAGE) when this build or machine has no GPU.
bool check_cuda_parity(const OpCase& c);
// The comparison itself: one line per disagreement or failure (an exception from the op, such as
// "no CUDA kernel", is one line), empty when the case agrees. Needs a GPU (cuda::available()).
std::vector<std::string> cuda_parity_errors(const OpCase& c);
// "" when every element is within atol + rtol * |expected|, else a report of the worst element.
std::string close_report(const Tensor& actual, const Tensor& expected, double rtol, double atol, const std::string& what);

// Element-by-element closeness with a readable report of the worst element.
void check_close(const Tensor& actual, const Tensor& expected, double rtol, double atol, const std::string& what);

}  // namespace vigt::test

// cases: anything callable returning std::vector<OpCase> (a function name or a lambda).
#define VIGT_OP_TEST(id, ...)                                                                       \
  TEST_CASE("op/" id "/forward") {                                                                  \
    for (const auto& c : (__VA_ARGS__)()) { CAPTURE(c.name); ::vigt::test::check_forward(c); }      \
  }                                                                                                 \
  TEST_CASE("op/" id "/gradcheck") {                                                                \
    for (const auto& c : (__VA_ARGS__)()) { CAPTURE(c.name); if (c.gradcheck) ::vigt::test::check_gradcheck(c); } \
  }                                                                                                 \
  TEST_CASE("op/" id "/noncontiguous") {                                                            \
    for (const auto& c : (__VA_ARGS__)()) { CAPTURE(c.name); if (c.noncontiguous) ::vigt::test::check_noncontiguous(c); } \
  }                                                                                                 \
  TEST_CASE("op/" id "/cuda") {                                                                     \
    for (const auto& c : (__VA_ARGS__)()) { CAPTURE(c.name); if (!::vigt::test::check_cuda_parity(c)) break; } \
  }

// The CUDA parity check must be able to fail: a device result that differs from the CPU's, an op
// with no CUDA kernel and an op that hands back a CPU tensor are each reported, and a correct op
// passes. Without a GPU these cases say they skipped.
#include <stdexcept>

#include "autograd/ops/ops.h"
#include "kernels/cuda/runtime.h"
#include "cuda/have_gpu.h"
#include "op_harness.h"
#include "reference.h"

using namespace vigt;
using vigt::test::have_gpu;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

OpCase doubling_case(test::OpFn op) {
  OpCase c;
  c.name = "cuda-self-test";
  c.inputs = {InputSpec{{5, 7}}};
  c.op = std::move(op);
  c.reference = [](const std::vector<Tensor>& in) { return ref::map(ref::Array::of(in[0]), [](double x) { return 2 * x; }).tensor(); };
  c.rtol = 0;
  c.atol = 0;  // x*2 is exact in binary floating point, on either device
  return c;
}

}  // namespace

TEST_CASE("harness/cuda parity passes a correct op and its gradient") {
  if (!have_gpu()) return;
  const auto errors = test::cuda_parity_errors(doubling_case([](const std::vector<Tensor>& in) { return mul(in[0], 2.0); }));
  for (const auto& e : errors) MESSAGE(e);
  CHECK(errors.empty());
}

TEST_CASE("harness/cuda parity catches a wrong device result") {
  if (!have_gpu()) return;
  OpCase c = doubling_case([](const std::vector<Tensor>& in) {
    if (in[0].device() == Device::cuda) return to_device(mul(to_device(in[0], Device::cpu), 2.0001), Device::cuda);
    return mul(in[0], 2.0);
  });
  c.gradcheck = false;
  const auto errors = test::cuda_parity_errors(c);
  REQUIRE(errors.size() == 3);  // f32, f64 and f64 on strided inputs
  CHECK(errors[0].find("forward (cuda vs cpu)") != std::string::npos);
}

TEST_CASE("harness/cuda parity catches a wrong device gradient") {
  if (!have_gpu()) return;
  // The forward is 2x on both devices; on the GPU half of it is detached, so its gradient is 1, not 2.
  OpCase c = doubling_case([](const std::vector<Tensor>& in) {
    if (in[0].device() == Device::cuda) return add(in[0], in[0].detach());
    return mul(in[0], 2.0);
  });
  const auto errors = test::cuda_parity_errors(c);
  REQUIRE(errors.size() == 2);  // f64 on contiguous and on strided inputs (f32 compares forwards only)
  CHECK(errors[0].find("gradient of input 0") != std::string::npos);
  CHECK(errors[1].find("strided cuda inputs") != std::string::npos);
}

TEST_CASE("harness/cuda parity reports an op without a CUDA kernel, and a CPU result") {
  if (!have_gpu()) return;
  const auto missing = test::cuda_parity_errors(doubling_case([](const std::vector<Tensor>& in) -> Tensor {
    if (in[0].device() == Device::cuda) throw std::runtime_error("some_op: no CUDA kernel in this build yet");
    return mul(in[0], 2.0);
  }));
  REQUIRE(missing.size() == 3);
  CHECK(missing[0].find("no CUDA kernel") != std::string::npos);
  const auto on_cpu = test::cuda_parity_errors(doubling_case([](const std::vector<Tensor>& in) {
    return mul(in[0].device() == Device::cuda ? to_device(in[0], Device::cpu) : in[0], 2.0);
  }));
  REQUIRE(on_cpu.size() == 3);
  CHECK(on_cpu[0].find("returned a cpu tensor") != std::string::npos);
}

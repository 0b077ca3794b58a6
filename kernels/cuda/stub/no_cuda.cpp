// A build without nvcc (VIGT_CUDA=OFF, or no CUDA toolkit) links this instead of the .cu files:
// the same entry points as kernels/cuda/*.h, so ops dispatch with a plain `if` and no #ifdef.
// available() is false and device_count() 0 (the CUDA tests skip); everything that would touch a
// GPU throws CudaError saying so. No tensor can reach a kernel here anyway: without init() no
// cuda tensor can be allocated (tensor/storage.cpp refuses), so these throws are a backstop.
#include "kernels/cuda/adamw.h"
#include "kernels/cuda/conv.h"
#include "kernels/cuda/copy.h"
#include "kernels/cuda/elementwise.h"
#include "kernels/cuda/grid_sample.h"
#include "kernels/cuda/index.h"
#include "kernels/cuda/layer_norm.h"
#include "kernels/cuda/linalg.h"
#include "kernels/cuda/loss.h"
#include "kernels/cuda/reduce.h"
#include "kernels/cuda/residual_fc_stack.h"
#include "kernels/cuda/resize.h"
#include "kernels/cuda/runtime.h"
#include "kernels/cuda/workspace.h"
#include "kernels/cuda/softmax.h"

namespace vigt::cuda {

namespace {
[[noreturn]] void no_cuda(const char* what) {
  throw CudaError(std::string(what) + ": this build has no CUDA backend (configured without nvcc or with VIGT_CUDA=OFF)");
}
}  // namespace

int device_count() { return 0; }
bool available() { return false; }
std::string device_name(int) { no_cuda("device_name"); }
void init() { no_cuda("cuda::init"); }
bool initialized() { return false; }
void synchronize() { no_cuda("cuda::synchronize"); }
void set_allow_tf32(bool on) {
  if (on) no_cuda("cuda::set_allow_tf32");
}
bool allow_tf32() { return false; }
DeviceAllocatorStats allocator_stats() { return {}; }
void empty_cache() {}
void* workspace_allocate(size_t) { no_cuda("cuda::workspace_allocate"); }
void workspace_release(void*, size_t) {}
void check(int status, const char* call, const char* file, int line) {
  if (status == 0) return;
  throw CudaError(std::string(file) + ":" + std::to_string(line) + ": " + call + " failed with status " + std::to_string(status) +
                  " (this build has no CUDA backend)");
}

void copy_strided(const Tensor&, const Tensor&) { no_cuda("copy"); }
void fill(const Tensor&, double) { no_cuda("fill"); }

void unary(UnaryOp, const Tensor&, const Tensor&) { no_cuda("unary"); }
void unary_backward(UnaryOp, const Tensor&, const Tensor&, const Tensor&, const Tensor&) { no_cuda("unary_backward"); }
void binary(BinaryOp, const Tensor&, const Tensor&, const Tensor&) { no_cuda("binary"); }
void compare(CompareOp, const Tensor&, const Tensor&, const Tensor&) { no_cuda("compare"); }
void clamp(const Tensor&, double, double, const Tensor&) { no_cuda("clamp"); }
void clamp_backward(const Tensor&, const Tensor&, double, double, const Tensor&) { no_cuda("clamp_backward"); }
void where(const Tensor&, const Tensor&, const Tensor&, const Tensor&) { no_cuda("where"); }
void axpby(double, const Tensor&, double, const Tensor&, const Tensor&) { no_cuda("axpby"); }
void divide_(const Tensor&, double) { no_cuda("divide_"); }

void reduce(ReduceOp, const Tensor&, const std::vector<int64_t>&, const Tensor&) { no_cuda("reduce"); }
bool cast_bf16_with_column_sums(const Tensor&, const Tensor&, const Tensor&) { no_cuda("cast_bf16_with_column_sums"); }
double sum_of_squares(const Tensor&) { no_cuda("sum_of_squares"); }
double sum_of_squares(const std::vector<Tensor>&) { no_cuda("sum_of_squares"); }

void softmax_forward(const Tensor&, int64_t, const Tensor&) { no_cuda("softmax"); }
void log_softmax_forward(const Tensor&, int64_t, const Tensor&) { no_cuda("log_softmax"); }
void softmax_backward(const Tensor&, const Tensor&, int64_t, const Tensor&) { no_cuda("softmax_backward"); }
void log_softmax_backward(const Tensor&, const Tensor&, int64_t, const Tensor&) { no_cuda("log_softmax_backward"); }

void layer_norm_forward(const Tensor&, const Tensor&, const Tensor&, double, const Tensor&, const Tensor&, const Tensor&) { no_cuda("layer_norm"); }
void layer_norm_backward(const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&) {
  no_cuda("layer_norm_backward");
}

void residual_fc_stack_forward(const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&,
                               const Tensor&, bool, const Tensor&) {
  no_cuda("residual_fc_stack");
}
void residual_fc_stack_backward(const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&,
                                const Tensor&, const Tensor&, bool, const Tensor&, const Tensor&, const Tensor&, const Tensor&,
                                const Tensor&, const Tensor&, const Tensor&, const Tensor&) {
  no_cuda("residual_fc_stack_backward");
}

void check_indices(const Tensor&, int64_t, const char*) { no_cuda("check_indices"); }
void index_select(const Tensor&, int64_t, const Tensor&, const Tensor&) { no_cuda("index_select"); }
void index_add(const Tensor&, int64_t, const Tensor&, const Tensor&) { no_cuda("index_add"); }
void gather(const Tensor&, int64_t, const Tensor&, const Tensor&) { no_cuda("gather"); }
void scatter_add(const Tensor&, int64_t, const Tensor&, const Tensor&) { no_cuda("scatter_add"); }

void bce_with_logits(const Tensor&, const Tensor&, const Tensor&) { no_cuda("bce_with_logits"); }
void bce_with_logits_backward(const Tensor&, const Tensor&, const Tensor&, double, const Tensor&) { no_cuda("bce_with_logits_backward"); }

void adamw_update_multi(const AdamWStep&, const std::vector<AdamWTensors>&) { no_cuda("adamw"); }
void adamw_update(const AdamWStep&, const Tensor&, const Tensor&, const Tensor&, const Tensor&) { no_cuda("adamw"); }

void bmm(const Tensor&, const Tensor&, const Tensor&, double, const Tensor&) { no_cuda("matmul"); }

void resize_forward(ResizeMode, const Tensor&, const ResizeAxis&, const ResizeAxis&, const Tensor&) { no_cuda("resize"); }
void resize_backward(ResizeMode, const Tensor&, const ResizeAxis&, const ResizeAxis&, const Tensor&) { no_cuda("resize_backward"); }
void resize_bilinear_antialias_forward(const Tensor&, int64_t, int64_t, const Tensor&) { no_cuda("resize_antialias"); }
void resize_bilinear_antialias_backward(const Tensor&, const Tensor&) { no_cuda("resize_antialias_backward"); }

void grid_sample_forward(const Tensor&, const Tensor&, GridPadding, bool, const Tensor&) { no_cuda("grid_sample"); }
void grid_sample_backward(const Tensor&, const Tensor&, const Tensor&, GridPadding, bool, const Tensor&, const Tensor&) { no_cuda("grid_sample_backward"); }

void conv2d_forward(const Tensor&, const Tensor&, const Tensor&, const Conv2dGeometry&, const Tensor&) { no_cuda("conv2d"); }
void conv2d_backward(const Tensor&, const Tensor&, const Tensor&, const Conv2dGeometry&, const Tensor&, const Tensor&, const Tensor&) { no_cuda("conv2d_backward"); }
void conv_transpose2d_forward(const Tensor&, const Tensor&, const Tensor&, const Conv2dGeometry&, const Tensor&) { no_cuda("conv_transpose2d"); }
void conv_transpose2d_backward(const Tensor&, const Tensor&, const Tensor&, const Conv2dGeometry&, const Tensor&, const Tensor&, const Tensor&) {
  no_cuda("conv_transpose2d_backward");
}

}  // namespace vigt::cuda

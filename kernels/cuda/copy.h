#pragma once
// Device copies and fills (the tensor layer reaches them through DeviceTensorOps, registered by
// vigt::cuda::init(); see kernels/cuda/copy.cu).
#include "tensor/tensor.h"

namespace vigt::cuda {

// dst[i] = src[i] converted to dst's dtype; both cuda tensors of one shape, any strides (src may be
// an expanded view with stride 0). Asynchronous on the default stream.
void copy_strided(const Tensor& dst, const Tensor& src);
// Every element of the cuda tensor t (any strides) set to value, converted as the CPU fill does.
void fill(const Tensor& t, double value);

}  // namespace vigt::cuda

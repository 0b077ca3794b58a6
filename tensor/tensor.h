#pragma once
// Tensor: shared storage + shape + strides (in elements) + offset + dtype + device.
//
// A Tensor is a cheap handle (one shared_ptr) to a TensorImpl. Views - reshape, permute, slice,
// expand - are new TensorImpls over the same Storage with other shape/strides/offset; nothing is
// copied until someone asks for contiguous(). The element at index (i0, i1, ...) lives at
//     storage.data + (offset + i0*strides[0] + i1*strides[1] + ...) * dtype_size
// and that one formula is all a kernel needs to read any view. docs/architecture.md draws it.
//
// This layer knows nothing about gradients beyond the slots that autograd fills in
// (AutogradMeta below); all differentiable ops live in autograd/ops.
#include <cstdint>
#include <functional>
#include <initializer_list>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "tensor/dtype.h"
#include "tensor/storage.h"

namespace vigt {

using Shape = std::vector<int64_t>;
std::string shape_str(const Shape& shape);  // "[2, 3, 4]"
int64_t shape_numel(const Shape& shape);
Shape contiguous_strides(const Shape& shape);
// Wraps a possibly negative dim into [0, ndim); throws naming `op` when out of range.
int64_t wrap_dim(int64_t dim, int64_t ndim, const char* op);

namespace autograd { struct Node; }
struct AutogradMeta;

struct TensorImpl {
  std::shared_ptr<Storage> storage;
  Shape shape;
  Shape strides;  // in elements; 0 for an expanded (broadcast) dim
  int64_t offset = 0;  // in elements
  DType dtype = DType::f32;
  std::shared_ptr<AutogradMeta> autograd;  // null until requires_grad or an op's output
};

class Tensor {
 public:
  Tensor() = default;
  explicit Tensor(std::shared_ptr<TensorImpl> impl) : impl_(std::move(impl)) {}

  bool defined() const { return impl_ != nullptr; }
  TensorImpl* impl() const { return impl_.get(); }
  const std::shared_ptr<TensorImpl>& impl_ptr() const { return impl_; }
  bool is_same(const Tensor& other) const { return impl_ == other.impl_; }

  // --- metadata -------------------------------------------------------------------------------
  const Shape& shape() const { return checked().shape; }
  const Shape& strides() const { return checked().strides; }
  int64_t dim() const { return int64_t(shape().size()); }
  int64_t size(int64_t d) const { return shape()[wrap_dim(d, dim(), "size")]; }
  int64_t stride(int64_t d) const { return strides()[wrap_dim(d, dim(), "stride")]; }
  int64_t offset() const { return checked().offset; }
  int64_t numel() const { return shape_numel(shape()); }
  DType dtype() const { return checked().dtype; }
  Device device() const { return checked().storage->device(); }
  size_t element_size() const { return dtype_size(dtype()); }
  bool is_contiguous() const;
  const std::shared_ptr<Storage>& storage() const { return checked().storage; }

  // --- data access ----------------------------------------------------------------------------
  // Pointer to element (0, 0, ...); checks the dtype so a float* never reads a double tensor.
  template <typename T> T* data() const {
    if (dtype() != dtype_of<T>::value)
      throw std::invalid_argument(std::string("data<T>(): tensor is ") + dtype_name(dtype()) +
                                  ", asked for " + dtype_name(dtype_of<T>::value));
    return static_cast<T*>(raw_data());
  }
  void* raw_data() const {
    return static_cast<char*>(storage()->data()) + offset() * int64_t(element_size());
  }
  // The single value of a one-element CPU tensor, converted to double.
  double item() const;
  // Element at a full index, converted to double (tests, printing; not for hot loops).
  double value_at(const std::vector<int64_t>& index) const;

  // --- in-place bookkeeping -------------------------------------------------------------------
  uint64_t version() const { return storage()->version(); }
  void bump_version() const { storage()->bump_version(); }

  // --- autograd slots (filled by autograd/; see autograd/engine.h) -----------------------------
  bool requires_grad() const;
  // Marks a leaf as a parameter-like tensor whose .grad() backward() fills. Throws on non-leaves.
  const Tensor& set_requires_grad(bool enabled = true) const;
  Tensor grad() const;       // undefined until a backward reached this leaf
  void set_grad(const Tensor& g) const;
  const std::shared_ptr<autograd::Node>& grad_fn() const;
  bool is_leaf() const { return grad_fn() == nullptr; }
  AutogradMeta& autograd_meta() const;  // created on first use

  // A new handle on the same data with no autograd history (shares storage and version counter).
  Tensor detach() const;

 private:
  const TensorImpl& checked() const {
    if (!impl_) throw std::logic_error("use of an undefined Tensor");
    return *impl_;
  }
  std::shared_ptr<TensorImpl> impl_;
};

struct AutogradMeta {
  bool requires_grad = false;
  Tensor grad;                               // accumulated gradient of a leaf
  std::shared_ptr<autograd::Node> grad_fn;   // the op that produced this tensor (null for leaves)
  int output_nr = 0;                         // which output of grad_fn this tensor is
};

// --- creation (no gradient history; the result is a leaf) ---------------------------------------
Tensor empty(const Shape& shape, DType dtype = DType::f32, Device device = Device::cpu);
Tensor zeros(const Shape& shape, DType dtype = DType::f32, Device device = Device::cpu);
Tensor ones(const Shape& shape, DType dtype = DType::f32, Device device = Device::cpu);
Tensor full(const Shape& shape, double value, DType dtype = DType::f32, Device device = Device::cpu);
Tensor scalar_tensor(double value, DType dtype = DType::f32, Device device = Device::cpu);
// [start, start+step, ...) up to end (exclusive).
Tensor arange(double start, double end, double step = 1.0, DType dtype = DType::f32);
// Copies `values` (numel(shape) of them, converted to `dtype`).
Tensor from_vector(const std::vector<double>& values, const Shape& shape, DType dtype = DType::f32);
template <typename T>
Tensor from_buffer(const T* data, const Shape& shape) {
  Tensor t = empty(shape, dtype_of<T>::value);
  std::copy(data, data + t.numel(), t.data<T>());
  return t;
}
Tensor empty_like(const Tensor& t);
Tensor zeros_like(const Tensor& t);

// Every element, in row-major order, converted to double (tests and printing).
std::vector<double> to_vector(const Tensor& t);

// --- raw data movement (no autograd; autograd/ops wraps these) ----------------------------------
// Copies src into dst elementwise (same shape; any strides, dtype conversion allowed). Bumps dst's version.
void copy_into(const Tensor& dst, const Tensor& src);
// `t` itself when already contiguous, else a contiguous copy.
Tensor contiguous_copy(const Tensor& t);
Tensor cast(const Tensor& t, DType dtype);       // always a new tensor
Tensor to_device(const Tensor& t, Device device);  // always a new tensor
// `t` itself when already on `device`, else to_device (no copy on the path that needs none).
Tensor on_device(const Tensor& t, Device device);
// Sets every element to `value`. Bumps the version.
void fill(const Tensor& t, double value);

// The CUDA backend registers its device-side copy (any strides, any dtype pair, both tensors on
// the device) and fill here when vigt::cuda::init() runs (kernels/cuda/copy.cu), so that
// copy_into, contiguous_copy, cast and fill work on device tensors without this layer depending
// on the CUDA runtime.
struct DeviceTensorOps {
  std::function<void(const Tensor& dst, const Tensor& src)> copy;
  std::function<void(const Tensor& t, double value)> fill;
};
void register_cuda_tensor_ops(DeviceTensorOps ops);

// Readable printing: shape, dtype, and the values (elided past `max_per_dim` per dimension).
std::string to_string(const Tensor& t, int64_t max_per_dim = 6);

}  // namespace vigt

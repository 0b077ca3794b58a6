#include "tensor/tensor.h"

#include <cmath>
#include <cstring>
#include <sstream>

#include "tensor/half.h"
#include "tensor/strided_loop.h"

namespace vigt {

std::string shape_str(const Shape& shape) {
  std::string s = "[";
  for (size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
  return s + "]";
}

int64_t shape_numel(const Shape& shape) {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;
  return n;
}

Shape contiguous_strides(const Shape& shape) {
  Shape strides(shape.size());
  int64_t s = 1;
  for (int64_t d = int64_t(shape.size()) - 1; d >= 0; --d) {
    strides[d] = s;
    s *= std::max<int64_t>(shape[d], 1);
  }
  return strides;
}

int64_t wrap_dim(int64_t dim, int64_t ndim, const char* op) {
  const int64_t lo = ndim == 0 ? -1 : -ndim, hi = ndim == 0 ? 0 : ndim - 1;
  if (dim < lo || dim > hi)
    throw std::out_of_range(std::string(op) + ": dim " + std::to_string(dim) + " out of range for a " +
                            std::to_string(ndim) + "-d tensor");
  return dim < 0 ? dim + std::max<int64_t>(ndim, 1) : dim;
}

bool Tensor::is_contiguous() const {
  const auto& sh = shape();
  const auto& st = strides();
  int64_t expected = 1;
  for (int64_t d = dim() - 1; d >= 0; --d) {
    if (sh[d] == 1) continue;
    if (st[d] != expected) return false;
    expected *= sh[d];
  }
  return true;
}

double Tensor::value_at(const std::vector<int64_t>& index) const {
  if (int64_t(index.size()) != dim())
    throw std::invalid_argument("value_at: index of rank " + std::to_string(index.size()) + " for a tensor of shape " + shape_str(shape()));
  if (device() != Device::cpu) return to_device(*this, Device::cpu).value_at(index);
  int64_t off = 0;
  for (int64_t d = 0; d < dim(); ++d) {
    if (index[d] < 0 || index[d] >= shape()[d]) throw std::out_of_range("value_at: index out of range for shape " + shape_str(shape()));
    off += index[d] * strides()[d];
  }
  const char* base = static_cast<const char*>(raw_data()) + off * int64_t(element_size());
  switch (dtype()) {
    case DType::f32: return *reinterpret_cast<const float*>(base);
    case DType::f64: return *reinterpret_cast<const double*>(base);
    case DType::i32: return *reinterpret_cast<const int32_t*>(base);
    case DType::i64: return double(*reinterpret_cast<const int64_t*>(base));
    case DType::u8: return *reinterpret_cast<const uint8_t*>(base);
    case DType::bf16: return bf16_to_float(*reinterpret_cast<const uint16_t*>(base));
    case DType::f16: return f16_to_float(*reinterpret_cast<const uint16_t*>(base));
  }
  return 0;
}

double Tensor::item() const {
  if (numel() != 1) throw std::invalid_argument("item(): tensor of shape " + shape_str(shape()) + " has " + std::to_string(numel()) + " elements, expected 1");
  return value_at(std::vector<int64_t>(dim(), 0));
}

AutogradMeta& Tensor::autograd_meta() const {
  auto& impl = const_cast<TensorImpl&>(checked());
  if (!impl.autograd) impl.autograd = std::make_shared<AutogradMeta>();
  return *impl.autograd;
}

bool Tensor::requires_grad() const {
  const auto& meta = checked().autograd;
  return meta && (meta->requires_grad || meta->grad_fn);
}

const Tensor& Tensor::set_requires_grad(bool enabled) const {
  if (!is_leaf()) throw std::logic_error("set_requires_grad: only leaf tensors can be marked (this one is the output of an op); use detach() first");
  if (enabled && !is_floating(dtype())) throw std::invalid_argument(std::string("set_requires_grad: only floating tensors can require gradients, this one is ") + dtype_name(dtype()));
  autograd_meta().requires_grad = enabled;
  return *this;
}

Tensor Tensor::grad() const {
  const auto& meta = checked().autograd;
  return meta ? meta->grad : Tensor();
}

void Tensor::set_grad(const Tensor& g) const { autograd_meta().grad = g; }

const std::shared_ptr<autograd::Node>& Tensor::grad_fn() const {
  static const std::shared_ptr<autograd::Node> none;
  const auto& meta = checked().autograd;
  return meta ? meta->grad_fn : none;
}

Tensor Tensor::detach() const {
  const TensorImpl& src = checked();
  auto impl = std::make_shared<TensorImpl>();
  impl->storage = src.storage;
  impl->shape = src.shape;
  impl->strides = src.strides;
  impl->offset = src.offset;
  impl->dtype = src.dtype;
  return Tensor(std::move(impl));
}

// --- creation ------------------------------------------------------------------------------------

Tensor empty(const Shape& shape, DType dtype, Device device) {
  for (int64_t d : shape)
    if (d < 0) throw std::invalid_argument("empty: negative dimension in shape " + shape_str(shape));
  auto impl = std::make_shared<TensorImpl>();
  impl->storage = Storage::allocate(size_t(shape_numel(shape)) * dtype_size(dtype), device);
  impl->shape = shape;
  impl->strides = contiguous_strides(shape);
  impl->dtype = dtype;
  return Tensor(std::move(impl));
}

Tensor full(const Shape& shape, double value, DType dtype, Device device) {
  Tensor t = empty(shape, dtype, device);
  fill(t, value);
  return t;
}
Tensor zeros(const Shape& shape, DType dtype, Device device) { return full(shape, 0.0, dtype, device); }
Tensor ones(const Shape& shape, DType dtype, Device device) { return full(shape, 1.0, dtype, device); }
Tensor scalar_tensor(double value, DType dtype, Device device) { return full({}, value, dtype, device); }
Tensor empty_like(const Tensor& t) { return empty(t.shape(), t.dtype(), t.device()); }
Tensor zeros_like(const Tensor& t) { return zeros(t.shape(), t.dtype(), t.device()); }

Tensor arange(double start, double end, double step, DType dtype) {
  if (step == 0) throw std::invalid_argument("arange: step must be non-zero");
  const int64_t n = std::max<int64_t>(0, int64_t(std::ceil((end - start) / step)));
  std::vector<double> v(n);
  for (int64_t i = 0; i < n; ++i) v[i] = start + double(i) * step;
  return from_vector(v, {n}, dtype);
}

Tensor from_vector(const std::vector<double>& values, const Shape& shape, DType dtype) {
  if (int64_t(values.size()) != shape_numel(shape))
    throw std::invalid_argument("from_vector: " + std::to_string(values.size()) + " values for shape " + shape_str(shape));
  Tensor src = empty(shape, DType::f64);
  std::memcpy(src.raw_data(), values.data(), values.size() * sizeof(double));
  return dtype == DType::f64 ? src : cast(src, dtype);
}

std::vector<double> to_vector(const Tensor& t) {
  Tensor c = cast(on_device(t, Device::cpu), DType::f64);
  const double* p = c.data<double>();
  return std::vector<double>(p, p + c.numel());
}

// --- copies and casts ----------------------------------------------------------------------------

namespace {

// Reads one element of any dtype as T (bf16/f16 through float).
template <typename Dst>
void copy_typed(const Tensor& dst, const Tensor& src) {
  const Shape& shape = dst.shape();
  auto run = [&](auto* s) {
    using Src = std::remove_pointer_t<decltype(s)>;
    for_each_strided(shape, {&dst.strides(), &src.strides()}, std::tuple<Dst*, Src*>{static_cast<Dst*>(dst.raw_data()), s},
                     [](auto ptrs, int64_t n, auto st) {
                       auto [d, x] = ptrs;
                       for (int64_t i = 0; i < n; ++i) d[i * st[0]] = static_cast<Dst>(x[i * st[1]]);
                     });
  };
  switch (src.dtype()) {
    case DType::f32: return run(static_cast<float*>(src.raw_data()));
    case DType::f64: return run(static_cast<double*>(src.raw_data()));
    case DType::i32: return run(static_cast<int32_t*>(src.raw_data()));
    case DType::i64: return run(static_cast<int64_t*>(src.raw_data()));
    case DType::u8: return run(static_cast<uint8_t*>(src.raw_data()));
    case DType::bf16:
    case DType::f16: {
      const bool bf = src.dtype() == DType::bf16;
      for_each_strided(shape, {&dst.strides(), &src.strides()},
                       std::tuple<Dst*, uint16_t*>{static_cast<Dst*>(dst.raw_data()), static_cast<uint16_t*>(src.raw_data())},
                       [bf](auto ptrs, int64_t n, auto st) {
                         auto [d, x] = ptrs;
                         for (int64_t i = 0; i < n; ++i) {
                           const uint16_t h = x[i * st[1]];
                           d[i * st[0]] = static_cast<Dst>(bf ? bf16_to_float(h) : f16_to_float(h));
                         }
                       });
      return;
    }
  }
}

void copy_to_half(const Tensor& dst, const Tensor& src) {
  Tensor s32 = src.dtype() == DType::f32 ? src : cast(src, DType::f32);
  const bool bf = dst.dtype() == DType::bf16;
  for_each_strided(dst.shape(), {&dst.strides(), &s32.strides()},
                   std::tuple<uint16_t*, float*>{static_cast<uint16_t*>(dst.raw_data()), static_cast<float*>(s32.raw_data())},
                   [bf](auto ptrs, int64_t n, auto st) {
                     auto [d, x] = ptrs;
                     for (int64_t i = 0; i < n; ++i) d[i * st[0]] = bf ? float_to_bf16(x[i * st[1]]) : float_to_f16(x[i * st[1]]);
                   });
}

}  // namespace

namespace {

DeviceTensorOps& device_tensor_ops() {
  static DeviceTensorOps ops;
  return ops;
}

const DeviceTensorOps& device_ops_or_throw(const char* op) {
  const DeviceTensorOps& ops = device_tensor_ops();
  if (!cuda_allocator() || !ops.copy)
    throw std::runtime_error(std::string(op) + ": a cuda tensor, but no CUDA backend is registered (a build without CUDA, or vigt::cuda::init() was not called)");
  return ops;
}

void raw_copy(const Tensor& dst, const Tensor& src) {
  cuda_allocator()->copy(dst.raw_data(), dst.device(), src.raw_data(), src.device(), size_t(src.numel()) * src.element_size());
}

// A copy that involves the device. Host<->device moves one contiguous block of src's dtype;
// strides and dtype conversion are done by the device copy kernel (or the CPU loop) on one side.
void copy_with_device(const Tensor& dst, const Tensor& src) {
  const DeviceTensorOps& ops = device_ops_or_throw("copy_into");
  if (dst.device() == Device::cuda && src.device() == Device::cuda) {
    ops.copy(dst, src);
    return;
  }
  if (dst.device() == Device::cuda) {  // host -> device
    const Tensor s = contiguous_copy(src);
    if (dst.is_contiguous() && dst.dtype() == s.dtype()) return raw_copy(dst, s);
    Tensor stage = empty(s.shape(), s.dtype(), Device::cuda);
    raw_copy(stage, s);
    ops.copy(dst, stage);
    return;
  }
  // device -> host
  Tensor s = src;
  if (!s.is_contiguous()) {
    s = empty(src.shape(), src.dtype(), Device::cuda);
    ops.copy(s, src);
  }
  if (dst.is_contiguous() && dst.dtype() == s.dtype()) return raw_copy(dst, s);
  Tensor stage = empty(s.shape(), s.dtype(), Device::cpu);
  raw_copy(stage, s);
  copy_into(dst, stage);
}

}  // namespace

void register_cuda_tensor_ops(DeviceTensorOps ops) { device_tensor_ops() = std::move(ops); }

void copy_into(const Tensor& dst, const Tensor& src) {
  if (dst.shape() != src.shape())
    throw std::invalid_argument("copy_into: shape " + shape_str(src.shape()) + " into " + shape_str(dst.shape()));
  if (dst.device() != Device::cpu || src.device() != Device::cpu) {
    if (dst.numel() > 0) copy_with_device(dst, src);
    dst.bump_version();
    return;
  }
  switch (dst.dtype()) {
    case DType::f32: copy_typed<float>(dst, src); break;
    case DType::f64: copy_typed<double>(dst, src); break;
    case DType::i32: copy_typed<int32_t>(dst, src); break;
    case DType::i64: copy_typed<int64_t>(dst, src); break;
    case DType::u8: copy_typed<uint8_t>(dst, src); break;
    case DType::bf16:
    case DType::f16: copy_to_half(dst, src); break;
  }
  dst.bump_version();
}

Tensor contiguous_copy(const Tensor& t) {
  if (t.is_contiguous()) return t;
  Tensor out = empty(t.shape(), t.dtype(), t.device());
  copy_into(out, t);
  return out;
}

Tensor cast(const Tensor& t, DType dtype) {
  Tensor out = empty(t.shape(), dtype, t.device());
  copy_into(out, t);
  return out;
}

Tensor on_device(const Tensor& t, Device device) { return t.device() == device ? t : to_device(t, device); }

Tensor to_device(const Tensor& t, Device device) {
  Tensor src = t.device() == Device::cpu ? contiguous_copy(t) : t;
  Tensor out = empty(t.shape(), t.dtype(), device);
  copy_into(out, src);
  return out;
}

void fill(const Tensor& t, double value) {
  if (t.device() != Device::cpu) {
    if (t.numel() > 0) device_ops_or_throw("fill").fill(t, value);
    t.bump_version();
    return;
  }
  if (t.dtype() == DType::bf16 || t.dtype() == DType::f16) {
    const uint16_t h = t.dtype() == DType::bf16 ? float_to_bf16(float(value)) : float_to_f16(float(value));
    for_each_strided(t.shape(), {&t.strides()}, std::tuple<uint16_t*>{static_cast<uint16_t*>(t.raw_data())},
                     [h](auto ptrs, int64_t n, auto st) {
                       for (int64_t i = 0; i < n; ++i) std::get<0>(ptrs)[i * st[0]] = h;
                     });
  } else {
    VIGT_DISPATCH_ALL(t.dtype(), "fill", [&] {
      const scalar_t v = static_cast<scalar_t>(value);
      for_each_strided(t.shape(), {&t.strides()}, std::tuple<scalar_t*>{static_cast<scalar_t*>(t.raw_data())},
                       [v](auto ptrs, int64_t n, auto st) {
                         for (int64_t i = 0; i < n; ++i) std::get<0>(ptrs)[i * st[0]] = v;
                       });
    });
  }
  t.bump_version();
}

// --- printing ------------------------------------------------------------------------------------

namespace {
void print_rec(std::ostringstream& os, const Tensor& t, std::vector<int64_t>& idx, int64_t d, int64_t max_per_dim) {
  if (d == t.dim()) {
    const double v = t.value_at(idx);
    if (is_floating(t.dtype())) os << v; else os << int64_t(v);
    return;
  }
  os << "[";
  const int64_t n = t.shape()[d];
  for (int64_t i = 0; i < n; ++i) {
    if (n > max_per_dim && i == max_per_dim / 2) {
      os << "...";
      i = n - max_per_dim / 2 - 1;
      os << ", ";
      continue;
    }
    idx[d] = i;
    print_rec(os, t, idx, d + 1, max_per_dim);
    if (i + 1 < n) os << (d + 1 < t.dim() ? ",\n" + std::string(d + 1, ' ') : ", ");
  }
  os << "]";
}
}  // namespace

std::string to_string(const Tensor& t, int64_t max_per_dim) {
  if (!t.defined()) return "Tensor(undefined)";
  std::ostringstream os;
  os.precision(6);
  os << "Tensor(shape=" << shape_str(t.shape()) << ", dtype=" << dtype_name(t.dtype()) << ", device=" << device_name(t.device());
  if (t.requires_grad()) os << ", requires_grad";
  os << ")\n";
  Tensor host = t.device() == Device::cpu ? t : to_device(t, Device::cpu);
  std::vector<int64_t> idx(host.dim(), 0);
  print_rec(os, host, idx, 0, std::max<int64_t>(max_per_dim, 2));
  return os.str();
}

}  // namespace vigt

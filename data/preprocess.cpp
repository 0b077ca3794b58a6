#include "data/preprocess.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <stdexcept>
#include <string>

namespace vigt::data {
namespace {

void check_image(const Tensor& image, DType dtype, const char* op) {
  if (!image.defined()) throw std::invalid_argument(std::string("data/preprocess.cpp ") + op + ": undefined image");
  if (image.dtype() != dtype || image.dim() != 3 || image.device() != Device::cpu)
    throw std::invalid_argument(std::string("data/preprocess.cpp ") + op + ": expected a CPU " + dtype_name(dtype) +
                                " [C, H, W] image, got " + dtype_name(image.dtype()) + " " + shape_str(image.shape()));
  if (image.numel() == 0) throw std::invalid_argument(std::string("data/preprocess.cpp ") + op + ": empty image " + shape_str(image.shape()));
}

uint8_t round_to_u8(float v) {
  // round_() of torch is half to even: nearbyint under the default rounding mode.
  const float r = std::nearbyint(v);
  return uint8_t(std::clamp(r, 0.0f, 255.0f));
}

}  // namespace

ImageSize shortest_side_size(ImageSize in, int64_t s) {
  if (in.height <= 0 || in.width <= 0 || s <= 0)
    throw std::invalid_argument("data/preprocess.cpp shortest_side_size: sizes must be positive (image " +
                                std::to_string(in.height) + "x" + std::to_string(in.width) + ", S = " + std::to_string(s) + ")");
  const int64_t short_side = std::min(in.height, in.width), long_side = std::max(in.height, in.width);
  // torchvision: new_long = int(requested_new_short * long / short), a Python float division.
  const int64_t new_long = int64_t(double(s * long_side) / double(short_side));
  return in.height <= in.width ? ImageSize{s, new_long} : ImageSize{new_long, s};
}

ImageSize backbone_input_size(ImageSize in, int64_t patch) {
  if (patch <= 0) throw std::invalid_argument("data/preprocess.cpp backbone_input_size: patch must be positive");
  const ImageSize out{in.height / patch * patch, in.width / patch * patch};
  if (out.height <= 0 || out.width <= 0)
    throw std::invalid_argument("data/preprocess.cpp backbone_input_size: image " + std::to_string(in.height) + "x" +
                                std::to_string(in.width) + " is smaller than one " + std::to_string(patch) + "-pixel patch");
  return out;
}

// aten/src/ATen/native/cpu/UpSampleKernel.cpp, HelperInterpBase::_compute_weights_aa with
// scalar_t = float, interp_size = 2, align_corners = false. The casts mirror aten's mixed
// float/double expressions one by one; changing any of them moves weights by an ulp, which is
// enough to flip a rounding to uint8 now and then.
AntialiasBilinearPlan::Axis AntialiasBilinearPlan::make_axis(int64_t in_size, int64_t out_size) {
  Axis a;
  const float scale = float(in_size) / float(out_size);             // area_pixel_compute_scale
  const float support = scale >= 1.0f ? float(1.0 * double(scale)) : 1.0f;  // (interp_size/2) * scale
  a.taps = int64_t(std::ceil(support)) * 2 + 1;
  a.first.resize(size_t(out_size));
  a.count.resize(size_t(out_size));
  a.weights.assign(size_t(out_size * a.taps), 0.0f);
  const float invscale = scale >= 1.0f ? float(1.0 / double(scale)) : 1.0f;
  for (int64_t i = 0; i < out_size; ++i) {
    const float center = float(double(scale) * (double(i) + 0.5));
    const int64_t xmin = std::max<int64_t>(int64_t(double(center - support) + 0.5), 0);
    const int64_t xsize = std::min<int64_t>(int64_t(double(center + support) + 0.5), in_size) - xmin;
    float* w = a.weights.data() + i * a.taps;
    float total = 0.0f;
    for (int64_t j = 0; j < xsize; ++j) {
      const float arg = float((double(float(j + xmin) - center) + 0.5) * double(invscale));
      const float x = std::abs(arg);
      w[j] = x < 1.0f ? float(1.0 - double(x)) : 0.0f;
      total += w[j];
    }
    if (total != 0.0f)
      for (int64_t j = 0; j < xsize; ++j) w[j] /= total;
    a.first[size_t(i)] = xmin;
    a.count[size_t(i)] = xsize;
  }
  return a;
}

AntialiasBilinearPlan::AntialiasBilinearPlan(ImageSize in, ImageSize out) : in_(in), out_(out) {
  if (in.height <= 0 || in.width <= 0 || out.height <= 0 || out.width <= 0)
    throw std::invalid_argument("data/preprocess.cpp AntialiasBilinearPlan: sizes must be positive");
  horizontal_ = make_axis(in.width, out.width);
  vertical_ = make_axis(in.height, out.height);
}

namespace {

// One output row of the width pass: d[x] = sum_j src[first[x] + j] * w[x][j], in tap order.
// aten: output = t0 * w0, then output += tj * wj, which its AVX2/AVX512 builds (compiled with FMA
// and GCC's default contraction) evaluate as fused multiply-adds; std::fma gives the same bits on
// every machine.
template <typename T>
[[gnu::always_inline]] inline void width_row(const T* s, float* d, int64_t ow, const int64_t* first, const int64_t* count,
                                             const float* weights, int64_t taps) {
  for (int64_t x = 0; x < ow; ++x) {
    const float* w = weights + x * taps;
    const T* p = s + first[x];
    float acc = float(p[0]) * w[0];
    for (int64_t j = 1; j < count[x]; ++j) acc = std::fma(float(p[j]), w[j], acc);
    d[x] = acc;
  }
}

// One output row of the height pass over `n` input rows `base + j * ow`; the same per-element
// order as width_row (vectorised across x, which does not change any element's operations).
[[gnu::always_inline]] inline void height_row(const float* base, float* d, int64_t ow, int64_t n, const float* w) {
  for (int64_t x = 0; x < ow; ++x) d[x] = base[x] * w[0];
  for (int64_t j = 1; j < n; ++j) {
    const float* s = base + j * ow;
    const float wj = w[j];
    for (int64_t x = 0; x < ow; ++x) d[x] = std::fma(s[x], wj, d[x]);
  }
}

// The same rows compiled for FMA hardware, so std::fma is one instruction instead of a libm call
// (~5x faster); chosen at run time, and bit-identical to the portable versions since an FMA is
// exactly rounded either way.
template <typename T>
__attribute__((target("avx2,fma"))) void width_row_fma(const T* s, float* d, int64_t ow, const int64_t* first,
                                                       const int64_t* count, const float* weights, int64_t taps) {
  width_row(s, d, ow, first, count, weights, taps);
}
template <typename T>
void width_row_portable(const T* s, float* d, int64_t ow, const int64_t* first, const int64_t* count,
                        const float* weights, int64_t taps) {
  width_row(s, d, ow, first, count, weights, taps);
}
__attribute__((target("avx2,fma"))) void height_row_fma(const float* base, float* d, int64_t ow, int64_t n, const float* w) {
  height_row(base, d, ow, n, w);
}
void height_row_portable(const float* base, float* d, int64_t ow, int64_t n, const float* w) { height_row(base, d, ow, n, w); }

std::atomic<bool> g_force_portable{false};

bool cpu_has_fma() {
  static const bool has = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  return has && !g_force_portable.load(std::memory_order_relaxed);
}

}  // namespace

void detail::force_portable_resize(bool portable) { g_force_portable.store(portable); }

template <typename T>
void AntialiasBilinearPlan::run(const T* src, float* dst, float* scratch, int64_t channels) const {
  const int64_t ih = in_.height, iw = in_.width, oh = out_.height, ow = out_.width;
  const bool do_h = iw != ow, do_v = ih != oh;
  const bool fma = cpu_has_fma();
  const auto width_fn = fma ? &width_row_fma<T> : &width_row_portable<T>;
  const auto height_fn = fma ? &height_row_fma : &height_row_portable;
  // Width pass into scratch [C, ih, ow] (or straight into dst when there is no height pass).
  float* hout = do_v ? scratch : dst;
  if (do_h) {
#pragma omp parallel for schedule(static) if (channels * ih * ow > 32768)
    for (int64_t row = 0; row < channels * ih; ++row)
      width_fn(src + row * iw, hout + row * ow, ow, horizontal_.first.data(), horizontal_.count.data(),
               horizontal_.weights.data(), horizontal_.taps);
  } else {
    for (int64_t k = 0; k < channels * ih * iw; ++k) hout[k] = float(src[k]);
  }
  if (!do_v) return;
#pragma omp parallel for schedule(static) if (channels * oh * ow > 32768)
  for (int64_t row = 0; row < channels * oh; ++row) {
    const int64_t c = row / oh, y = row % oh;
    height_fn(hout + (c * ih + vertical_.first[size_t(y)]) * ow, dst + row * ow, ow, vertical_.count[size_t(y)],
              vertical_.weights.data() + y * vertical_.taps);
  }
}

template void AntialiasBilinearPlan::run<uint8_t>(const uint8_t*, float*, float*, int64_t) const;
template void AntialiasBilinearPlan::run<float>(const float*, float*, float*, int64_t) const;

Tensor resize_bilinear_antialias(const Tensor& image, ImageSize out) {
  check_image(image, DType::f32, "resize_bilinear_antialias");
  const Tensor src = contiguous_copy(image);
  const int64_t c = src.size(0);
  const AntialiasBilinearPlan plan({src.size(1), src.size(2)}, out);
  Tensor dst = empty({c, out.height, out.width}, DType::f32);
  std::vector<float> scratch(size_t(c * plan.scratch_per_channel()));
  plan.run(src.data<float>(), dst.data<float>(), scratch.data(), c);
  return dst;
}

Tensor resize_shortest_side_u8(const Tensor& image, int64_t shortest_side) {
  ImagePreprocessor pre(shortest_side);
  return pre.resize_u8(image);
}

Tensor normalize_imagenet(const Tensor& image_u8) {
  check_image(image_u8, DType::u8, "normalize_imagenet");
  if (image_u8.size(0) != 3)
    throw std::invalid_argument("data/preprocess.cpp normalize_imagenet: expected 3 channels (RGB), got " + shape_str(image_u8.shape()));
  const Tensor src = contiguous_copy(image_u8);
  Tensor out = empty(src.shape(), DType::f32);
  const int64_t plane = src.size(1) * src.size(2);
  const uint8_t* s = src.data<uint8_t>();
  float* d = out.data<float>();
  const float inv255 = float(1.0 / 255.0);
  for (int64_t c = 0; c < 3; ++c)
    for (int64_t k = 0; k < plane; ++k) {
      const float scaled = float(s[c * plane + k]) * inv255;
      d[c * plane + k] = (scaled - kImagenetMean[c]) / kImagenetStd[c];
    }
  return out;
}

ImagePreprocessor::ImagePreprocessor(int64_t shortest_side) : shortest_side_(shortest_side) {
  if (shortest_side <= 0) throw std::invalid_argument("data/preprocess.cpp ImagePreprocessor: shortest side must be positive");
}

const AntialiasBilinearPlan& ImagePreprocessor::plan_for(ImageSize in) {
  for (const auto& p : plans_)
    if (p.in() == in) return p;
  plans_.emplace_back(in, shortest_side_size(in, shortest_side_));
  return plans_.back();
}

Tensor ImagePreprocessor::resize_u8(const Tensor& image) {
  check_image(image, DType::u8, "ImagePreprocessor::resize_u8");
  const Tensor src = contiguous_copy(image);
  const int64_t c = src.size(0);
  const AntialiasBilinearPlan& plan = plan_for({src.size(1), src.size(2)});
  const ImageSize out = plan.out();
  const size_t scratch_n = size_t(c * plan.scratch_per_channel()), out_n = size_t(c * out.height * out.width);
  if (scratch_.size() < scratch_n) scratch_.resize(scratch_n);
  if (resized_.size() < out_n) resized_.resize(out_n);
  plan.run(src.data<uint8_t>(), resized_.data(), scratch_.data(), c);
  Tensor dst = empty({c, out.height, out.width}, DType::u8);
  uint8_t* d = dst.data<uint8_t>();
  for (size_t k = 0; k < out_n; ++k) d[k] = round_to_u8(resized_[k]);
  return dst;
}

Tensor ImagePreprocessor::operator()(const Tensor& image) { return normalize_imagenet(resize_u8(image)); }

}  // namespace vigt::data

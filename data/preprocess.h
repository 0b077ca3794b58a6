#pragma once
// Camera image preprocessing, identical to the official demo (vigt-reference.md 2.1; the fixture
// README "Preprocessing"):
//   1. torchvision v2 Resize(size=S) on the uint8 image: shorter side -> S, longer side
//      int(S * long / short); bilinear with antialias, by torchvision's float path (cast to
//      float32, PyTorch's separable antialiased bilinear, round half to even, back to uint8);
//   2. ToDtype(float32, scale=True): x * float32(1/255);
//   3. Normalize with the ImageNet mean/std: (x - mean) / std in float32.
// The backbone later resizes once more to a multiple of 14 per side (a model op; only its target
// size lives here).
#include <cstdint>
#include <utility>
#include <vector>

#include "tensor/tensor.h"

namespace vigt::data {

struct ImageSize {
  int64_t height = 0, width = 0;
  bool operator==(const ImageSize&) const = default;
};

// torchvision's size rule for Resize(size=S) (an int): the shorter side becomes S and the longer
// int(S * long / short) (truncated, computed in double as Python does: 1600x900, S=56 -> 99x56).
// Throws std::invalid_argument for non-positive sizes.
ImageSize shortest_side_size(ImageSize in, int64_t shortest_side);

// The backbone's input size: each side floored to a multiple of `patch` (DINOv2: 14), e.g.
// 56x99 -> 56x98. Throws std::invalid_argument when a side would become 0.
ImageSize backbone_input_size(ImageSize in, int64_t patch = 14);

// Precomputed weights of PyTorch's antialiased bilinear resize (aten upsample_bilinear2d_aa,
// align_corners=False) for one input size -> output size: a separable triangle filter whose support
// is scaled by the downscale factor (PIL's BILINEAR), weights in float32 normalised per output
// pixel, exactly as aten computes them (float32 with the same double intermediates), and each
// output summed tap by tap with fused multiply-adds (aten's AVX2/AVX512 builds contract its
// `output += t * w` into FMAs; with separate multiply and add 3201 of the 16464 values of the
// fixture's vit/input_resized_cam0 come out 1 ulp off, with FMAs all are bitwise equal), so that
// the float result - and hence its rounding to uint8 - agrees bit for bit.
class AntialiasBilinearPlan {
 public:
  AntialiasBilinearPlan() = default;
  AntialiasBilinearPlan(ImageSize in, ImageSize out);

  ImageSize in() const { return in_; }
  ImageSize out() const { return out_; }
  // Floats of scratch run() needs per channel (the horizontally resized, not yet vertical, image).
  int64_t scratch_per_channel() const { return in_.height * out_.width; }

  // src: [channels, in.height, in.width] contiguous (uint8_t or float); dst: [channels, out.height,
  // out.width] contiguous float; scratch: channels * scratch_per_channel() floats. Width pass
  // first, then height (aten's order: it matters for the float rounding); a pass whose size does
  // not change is skipped as aten skips it. Parallel over rows; each output is one thread's
  // sequential sum, so the result does not depend on the thread count.
  template <typename T>
  void run(const T* src, float* dst, float* scratch, int64_t channels) const;

 private:
  struct Axis {
    int64_t taps = 0;                // max taps per output sample (row stride of `weights`)
    std::vector<int64_t> first;      // [out]: first input index
    std::vector<int64_t> count;      // [out]: taps used
    std::vector<float> weights;      // [out, taps]
  };
  static Axis make_axis(int64_t in_size, int64_t out_size);
  ImageSize in_, out_;
  Axis horizontal_, vertical_;
};

// f32 [C, H, W] (any strides) -> f32 [C, out.height, out.width]: the float antialiased bilinear resize.
Tensor resize_bilinear_antialias(const Tensor& image, ImageSize out);

// u8 [3, H, W] (any C, any strides) -> u8 [C, h, w] with shortest side S: the float path above,
// then round half to even (the result of non-negative weights summing to 1 stays in [0, 255]; it
// is clamped anyway). This reproduces the fixture's `images_u8` (bit for bit from a PIL-identical
// decode, JpegDecoder::libjpeg_turbo; within 1 level from stb's decode), not `images_u8_avx2`.
Tensor resize_shortest_side_u8(const Tensor& image, int64_t shortest_side);

inline constexpr float kImagenetMean[3] = {0.485f, 0.456f, 0.406f};
inline constexpr float kImagenetStd[3] = {0.229f, 0.224f, 0.225f};

// u8 [3, H, W] -> f32 [3, H, W]: (x * float32(1/255) - mean[c]) / std[c], each step rounded to
// float32 as torchvision does it (a multiplication by 1/255, then a true division by std).
Tensor normalize_imagenet(const Tensor& image_u8);

// Reusable preprocessing for a stream of frames: keeps the resize plans per input size and the
// scratch buffers, so steady-state calls allocate only their output tensors.
class ImagePreprocessor {
 public:
  explicit ImagePreprocessor(int64_t shortest_side);
  int64_t shortest_side() const { return shortest_side_; }
  // u8 [C, H, W] -> u8 [C, h, w] (resize_shortest_side_u8).
  Tensor resize_u8(const Tensor& image);
  // u8 [3, H, W] -> f32 [3, h, w]: resize then normalize_imagenet (the network input).
  Tensor operator()(const Tensor& image);

 private:
  const AntialiasBilinearPlan& plan_for(ImageSize in);
  int64_t shortest_side_;
  std::vector<AntialiasBilinearPlan> plans_;
  std::vector<float> scratch_, resized_;
};

namespace detail {
// Tests only: true makes the resize use its portable rows even on FMA hardware, so that a test can
// check both dispatch targets give the same bits.
void force_portable_resize(bool portable);
}  // namespace detail

}  // namespace vigt::data

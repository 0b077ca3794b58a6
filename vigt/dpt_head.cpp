#include "vigt/dpt_head.h"

#include <cmath>

#include "autograd/ops/ops.h"

namespace vigt::model {

Tensor sincos_uv_embedding(int64_t channels, int64_t h, int64_t w, double aspect, Device device) {
  const int64_t quarter = channels / 4;
  const double diag = std::sqrt(aspect * aspect + 1.0);
  const double span_u = aspect / diag, span_v = 1.0 / diag;
  auto linspace = [](double lo, double hi, int64_t n, int64_t i) { return n == 1 ? lo : lo + (hi - lo) * double(i) / double(n - 1); };
  Tensor pe = empty({channels, h, w});
  float* p = pe.data<float>();
  for (int64_t k = 0; k < quarter; ++k) {
    // Official: float32 omega = 1 / 100^(k / (C/4)).
    const float omega = 1.0f / std::pow(100.0f, float(k) / float(quarter));
    for (int64_t i = 0; i < h; ++i)
      for (int64_t j = 0; j < w; ++j) {
        const float u = float(linspace(-span_u * double(w - 1) / double(w), span_u * double(w - 1) / double(w), w, j));
        const float v = float(linspace(-span_v * double(h - 1) / double(h), span_v * double(h - 1) / double(h), h, i));
        const int64_t at = i * w + j;
        p[(0 * quarter + k) * h * w + at] = std::sin(u * omega);
        p[(1 * quarter + k) * h * w + at] = std::cos(u * omega);
        p[(2 * quarter + k) * h * w + at] = std::sin(v * omega);
        p[(3 * quarter + k) * h * w + at] = std::cos(v * omega);
      }
  }
  return on_device(pe, device);
}

ResidualConvUnit::ResidualConvUnit(int64_t f, Generator& gen) {
  conv1 = register_module("conv1", std::make_shared<nn::Conv2d>(f, f, 3, 1, 1, true, gen));
  conv2 = register_module("conv2", std::make_shared<nn::Conv2d>(f, f, 3, 1, 1, true, gen));
}

Tensor ResidualConvUnit::forward(const Tensor& x) const {
  Tensor r = relu(x);                                          // in-place in the official code
  return r + conv2->forward(relu(conv1->forward(r)));          // [B, F, h, w]
}

FeatureFusionBlock::FeatureFusionBlock(int64_t f, bool has_skip, Generator& gen) {
  if (has_skip) res1 = register_module("res1", std::make_shared<ResidualConvUnit>(f, gen));
  res2 = register_module("res2", std::make_shared<ResidualConvUnit>(f, gen));
  out_conv = register_module("out_conv", std::make_shared<nn::Conv2d>(f, f, 1, 1, 0, true, gen));
}

Tensor FeatureFusionBlock::forward(const Tensor& x, const Tensor& skip, std::array<int64_t, 2> size) const {
  Tensor out = skip.defined() ? x + res1->forward(skip) : x;                       // [B, F, h, w]
  out = res2->forward(out);                                                         // [B, F, h, w]
  if (size[0] == 0) size = {2 * out.size(2), 2 * out.size(3)};
  return out_conv->forward(interpolate_bilinear(out, size, /*align_corners=*/true)); // [B, F, size]
}

DptHead::DptHead(const ViGTConfig& c, Generator& gen) : config(c) {
  const int64_t E = c.dpt_input_channels, F = c.dpt_output_channels;
  const auto& oc = c.dpt_out_channels;
  norm = register_module("norm", std::make_shared<nn::LayerNorm>(E, 1e-5));
  for (int i = 0; i < 4; ++i)
    projects.push_back(register_module_at("projects." + std::to_string(i), std::make_shared<nn::Conv2d>(E, oc[i], 1, 1, 0, true, gen)));
  resize0 = register_module_at("resize_layers.0", std::make_shared<nn::ConvTranspose2d>(oc[0], oc[0], 4, 4, 0, true, gen));
  resize1 = register_module_at("resize_layers.1", std::make_shared<nn::ConvTranspose2d>(oc[1], oc[1], 2, 2, 0, true, gen));
  resize3 = register_module_at("resize_layers.3", std::make_shared<nn::Conv2d>(oc[3], oc[3], 3, 2, 1, true, gen));
  for (int i = 0; i < 4; ++i)
    layer_rn.push_back(register_module_at("scratch.layer" + std::to_string(i + 1) + "_rn", std::make_shared<nn::Conv2d>(oc[i], F, 3, 1, 1, false, gen)));
  for (int i = 0; i < 4; ++i)
    refinenet.push_back(register_module_at("scratch.refinenet" + std::to_string(i + 1), std::make_shared<FeatureFusionBlock>(F, /*has_skip=*/i < 3, gen)));
  output_conv1 = register_module_at("scratch.output_conv1", std::make_shared<nn::Conv2d>(F, F, 3, 1, 1, true, gen));
}

Tensor DptHead::resize_level_tokens(const Tensor& tokens) const {
  const int64_t B = tokens.size(0), E = tokens.size(2);
  const int64_t qh = config.dpt_original_shape[0], qw = config.dpt_original_shape[1];
  const int64_t hi = config.dpt_output_shape[0] / 4, wi = config.dpt_output_shape[1] / 4;
  Tensor grid = reshape(permute(tokens, {0, 2, 1}), {B, E, qh, qw});               // [B, E, qh, qw], token = qw*row + col
  grid = interpolate_bilinear(grid, {hi, wi}, /*align_corners=*/true);              // [B, E, hi, wi]
  return permute(reshape(grid, {B, E, hi * wi}), {0, 2, 1});                        // [B, hi*wi, E]
}

Tensor DptHead::scaled_uv_embedding(int64_t channels, int64_t h, int64_t w, Device device) const {
  return uv_embeddings_.get({channels, h, w, device}, [&] {
    const double aspect = double(config.dpt_output_shape[1]) / double(config.dpt_output_shape[0]);
    return sincos_uv_embedding(channels, h, w, aspect, device) * 0.1;
  });
}

Tensor DptHead::forward(const std::vector<Tensor>& bev_tokens) const {
  const int64_t Ho = config.dpt_output_shape[0], Wo = config.dpt_output_shape[1];
  const int64_t hi = Ho / 4, wi = Wo / 4;
  std::vector<Tensor> levels;
  for (int i = 0; i < 4; ++i) {
    Tensor t = norm->forward(resize_level_tokens(bev_tokens[i]));                   // [B, hi*wi, E]
    const int64_t B = t.size(0), E = t.size(2);
    Tensor x = reshape(permute(t, {0, 2, 1}), {B, E, hi, wi});                      // [B, E, hi, wi]
    x = projects[i]->forward(x);                                                    // [B, oc_i, hi, wi]
    if (config.dpt_pos_embed) x = x + scaled_uv_embedding(x.size(1), hi, wi, x.device());
    if (i == 0) x = resize0->forward(x);                                            // [B, oc0, 4hi, 4wi]
    if (i == 1) x = resize1->forward(x);                                            // [B, oc1, 2hi, 2wi]
    if (i == 3) x = resize3->forward(x);                                            // [B, oc3, hi/2, wi/2]
    levels.push_back(layer_rn[i]->forward(x));                                      // [B, F, ...]
  }
  auto size_of = [](const Tensor& t) { return std::array<int64_t, 2>{t.size(2), t.size(3)}; };
  Tensor out = refinenet[3]->forward(levels[3], Tensor(), size_of(levels[2]));       // [B, F, hi, wi]
  out = refinenet[2]->forward(out, levels[2], size_of(levels[1]));                  // [B, F, 2hi, 2wi]
  out = refinenet[1]->forward(out, levels[1], size_of(levels[0]));                  // [B, F, 4hi, 4wi]
  out = refinenet[0]->forward(out, levels[0], {0, 0});                              // [B, F, 8hi, 8wi]
  out = output_conv1->forward(out);                                                 // [B, F, 8hi, 8wi]
  out = interpolate_bilinear(out, {Ho, Wo}, /*align_corners=*/true);                // [B, F, Ho, Wo]
  if (config.dpt_pos_embed) out = out + scaled_uv_embedding(out.size(1), Ho, Wo, out.device());
  return out;
}

}  // namespace vigt::model

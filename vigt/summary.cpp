#include "vigt/summary.h"

#include <cstdio>
#include <sstream>

namespace vigt::model {

std::vector<ModuleCount> parameter_summary(const ViGT& model) {
  std::vector<ModuleCount> out;
  out.push_back({"model.encoder.cam_encoder", model.cam_encoder->num_parameters()});
  for (size_t p = 0; p < model.projectors->size(); ++p)
    out.push_back({"model.encoder.latent_encoder.projectors." + std::to_string(p), (*model.projectors)[p].num_parameters()});
  out.push_back({"model.encoder.latent_decoder.dpt", model.dpt->num_parameters()});
  out.push_back({"model.decoder", model.decoder->num_parameters()});
  return out;
}

FlopCount forward_flops(const ViGTConfig& c, int64_t cameras, int64_t height, int64_t width) {
  const BackboneConfig& b = c.backbone;
  const double p = double(b.patch_size), E = double(b.embed_dim), hidden = E * b.mlp_ratio;
  const double h0 = double(height / b.patch_size), w0 = double(width / b.patch_size);
  const double N = 1 + h0 * w0;
  FlopCount f;
  const double per_block = 2 * N * E * 3 * E + 2 * 2 * N * N * E + 2 * N * E * E + 2 * 2 * N * E * hidden;
  double embed = 2 * h0 * w0 * E * 3 * p * p;  // the 14x14/14 patch convolution
  if (!b.conv_stem.empty()) {  // 3x3 stride-2 layers, then the 1x1 to E
    double in = 3, pixels = double(height) * double(width);
    embed = 0;
    for (int64_t ch : b.conv_stem) pixels /= 4, embed += 2 * pixels * double(ch) * in * 9, in = double(ch);
    embed += 2 * h0 * w0 * E * in;
  }
  f.vit = double(cameras) * (embed + double(b.depth) * per_block);

  const double Eq = double(c.cam2bev_feature_size), Q = double(c.cam2bev_bev_shape[0] * c.cam2bev_bev_shape[1]);
  const double L = double(cameras) * N;
  const double ca = 2 * Q * Eq * Eq + 2 * 2 * L * Eq * Eq + 2 * 2 * Q * L * Eq + 2 * Q * Eq * Eq + 2 * 2 * Q * Eq * Eq;
  const double sa = 2 * 3 * Q * Eq * Eq + 2 * 2 * Q * Q * Eq + 2 * Q * Eq * Eq + 2 * 2 * Q * Eq * Eq;
  f.projectors = double(c.cam2bev_num_layers) * (2 * ca + (c.cam2bev_use_sa ? sa : 0));

  const double Ho = double(c.dpt_output_shape[0]), Wo = double(c.dpt_output_shape[1]);
  const double hi = Ho / 4, wi = Wo / 4, F = double(c.dpt_output_channels), Ed = double(c.dpt_input_channels);
  const double sizes[4] = {4 * hi * 4 * wi, 2 * hi * 2 * wi, hi * wi, (hi / 2) * (wi / 2)};  // pixels per level
  double dpt = 0;
  for (int i = 0; i < 4; ++i) {
    const double oc = double(c.dpt_out_channels[i]);
    dpt += 2 * hi * wi * Ed * oc;                                   // projects (1x1)
    if (i == 0) dpt += 2 * hi * wi * oc * oc * 16;                  // ConvT k4 s4
    if (i == 1) dpt += 2 * hi * wi * oc * oc * 4;                   // ConvT k2 s2
    if (i == 3) dpt += 2 * sizes[3] * oc * oc * 9;                  // Conv k3 s2
    dpt += 2 * sizes[i] * oc * F * 9;                               // layer_rn 3x3
  }
  const double rcu = 2 * 2 * F * F * 9;                             // per pixel, one residual conv unit
  dpt += sizes[3] * rcu + 2 * sizes[2] * F * F;                     // refinenet4: res2, out_conv at the next size
  dpt += 2 * sizes[2] * rcu + 2 * sizes[1] * F * F;                 // refinenet3
  dpt += 2 * sizes[1] * rcu + 2 * sizes[0] * F * F;                 // refinenet2
  dpt += 2 * sizes[0] * rcu + 2 * 4 * sizes[0] * F * F;             // refinenet1 (out at 2x)
  dpt += 2 * 4 * sizes[0] * F * F * 9;                              // output_conv1 at 2x
  f.dpt = dpt;

  const double Fd = double(c.implicit_f_channels), W = double(c.implicit_width), blocks = double(c.implicit_num_blocks);
  const double resfc = 2 * 2 * W * W;
  f.decoder_per_point = 2 * Fd * W + 2 * 3 * W + resfc + 2 * W * 2 + 2 * 3 * W + blocks * (2 * 2 * Fd * W + resfc) + 2 * W;
  return f;
}

std::string summary_text(const ViGT& model, int64_t cameras, int64_t height, int64_t width, int64_t points) {
  std::ostringstream os;
  char line[256];
  for (const ModuleCount& m : parameter_summary(model)) {
    std::snprintf(line, sizeof line, "%-48s %14lld\n", m.name.c_str(), (long long)m.parameters);
    os << line;
  }
  os << "parameters: " << model.num_parameters() << "\n";
  os << "trainable parameters: " << model.num_parameters(true) << "\n";
  os << "state-dict tensors: " << model.state_dict().size() << "\n";
  const FlopCount f = forward_flops(model.config, cameras, height, width);
  std::snprintf(line, sizeof line, "forward GFLOPs (%lld cameras of %lldx%lld): vit %.2f, projectors %.2f, dpt %.2f, encode total %.2f\n",
                (long long)cameras, (long long)height, (long long)width, f.vit / 1e9, f.projectors / 1e9, f.dpt / 1e9, f.encode() / 1e9);
  os << line;
  std::snprintf(line, sizeof line, "decoder: %.1f kFLOP per point, %.2f GFLOPs for %lld points\n", f.decoder_per_point / 1e3,
                f.decoder_per_point * double(points) / 1e9, (long long)points);
  os << line;
  return os.str();
}

}  // namespace vigt::model

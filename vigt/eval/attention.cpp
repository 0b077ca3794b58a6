#include "vigt/eval/attention.h"

#include <cmath>
#include <stdexcept>

#include "autograd/grad_mode.h"
#include "autograd/ops/ops.h"

namespace vigt::eval {

AttentionMaps projector_attention(const model::ViGT& model, const model::CameraSet& cams, const model::EncodeTrace& trace,
                                  int64_t p) {
  if (p < 0 || p >= int64_t(trace.kv.size())) throw std::invalid_argument("projector_attention: projector " + std::to_string(p) + " out of range");
  NoGradGuard no_grad;
  const auto& proj = (*model.projectors)[size_t(p)];
  const auto& layer = *proj.attn_1;
  const auto& mha = *layer.attention;
  const int64_t E = mha.embed_dim, H = mha.num_heads, Dh = E / H;
  Tensor kv = select(trace.kv[size_t(p)], 0, 0);                                  // [L, E] (first sample)
  Tensor q = linear(layer.q_norm->forward(proj.bev_queries), narrow(mha.in_proj_weight, 0, 0, E), narrow(mha.in_proj_bias, 0, 0, E));  // [Q, E]
  Tensor k = linear(layer.kv_norm->forward(kv), narrow(mha.in_proj_weight, 0, E, E), narrow(mha.in_proj_bias, 0, E, E));              // [L, E]
  const int64_t Q = q.size(0), L = k.size(0);
  q = permute(reshape(q, {Q, H, Dh}), {1, 0, 2});                                 // [H, Q, Dh]
  k = permute(reshape(k, {L, H, Dh}), {1, 2, 0});                                 // [H, Dh, L]
  Tensor s = matmul(q, k) * (1.0 / std::sqrt(double(Dh)));                         // [H, Q, L]
  if (proj.routing_bias.defined()) s = s + proj.routing_scores({model.camera_grids(cams)}, L);  // the learned prior, + [1, Q, L]
  if (trace.key_padding_mask.defined()) {
    Tensor pad = unsqueeze(unsqueeze(select(trace.key_padding_mask, 0, 0), 0), 0);  // [1, 1, L]
    s = where(gt(to_dtype(pad, DType::f32), 0.5), full({}, -1e30), s);
  }
  AttentionMaps out;
  out.weights = contiguous(mean(softmax(s, 2), {0}));                             // [Q, L]
  out.bev_h = model.config.cam2bev_bev_shape[0];
  out.bev_w = model.config.cam2bev_bev_shape[1];
  const int64_t patch = model.config.backbone.patch_size;
  int64_t off = 0;
  for (const Tensor& im : cams.images) {
    CameraTokens c;
    c.offset = off;
    c.grid_h = im.size(1) / patch;
    c.grid_w = im.size(2) / patch;
    off += c.grid_h * c.grid_w + 1;  // patches, then the CLS token
    out.cameras.push_back(c);
  }
  if (off > L) throw std::invalid_argument("projector_attention: the cameras hold more tokens than the trace's kv");
  return out;
}

std::vector<float> AttentionMaps::camera_to_bev(int64_t camera) const {
  const CameraTokens& c = cameras.at(size_t(camera));
  const int64_t L = weights.size(1);
  const float* w = weights.data<float>();
  std::vector<float> m(size_t(bev_h * bev_w), 0.0f);
  for (int64_t q = 0; q < bev_h * bev_w; ++q)
    for (int64_t t = 0; t < c.grid_h * c.grid_w; ++t) m[size_t(q)] += w[q * L + c.offset + t];
  return m;
}

AttentionMaps::Selectivity AttentionMaps::selectivity() const {
  const int64_t Q = weights.size(0), L = weights.size(1);
  const float* w = weights.data<float>();
  std::vector<double> mean(size_t(L), 0.0);
  for (int64_t q = 0; q < Q; ++q)
    for (int64_t t = 0; t < L; ++t) mean[size_t(t)] += double(w[q * L + t]) / double(Q);
  Selectivity s;
  for (int64_t q = 0; q < Q; ++q) {
    double h = 0, tv = 0;
    for (int64_t t = 0; t < L; ++t) {
      const double a = w[q * L + t];
      if (a > 0) h -= a * std::log(a);
      tv += 0.5 * std::abs(a - mean[size_t(t)]);
    }
    s.entropy += (L > 1 ? h / std::log(double(L)) : 0.0) / double(Q);
    s.spread += tv / double(Q);
  }
  return s;
}

AttentionMaps::Routing AttentionMaps::geometric_routing(const std::vector<CameraGeometry>& geometry,
                                                        const std::array<double, 3>& roi_min,
                                                        const std::array<double, 3>& roi_max, double z, int64_t patch) const {
  if (geometry.size() != cameras.size()) throw std::invalid_argument("geometric_routing: one geometry per camera");
  const int64_t L = weights.size(1);
  const float* w = weights.data<float>();
  int64_t keys = 0;  // patch and CLS tokens: what uniform attention spreads over
  for (const CameraTokens& c : cameras) keys += c.grid_h * c.grid_w + 1;
  Routing r;
  for (int64_t row = 0; row < bev_h; ++row)
    for (int64_t col = 0; col < bev_w; ++col) {
      const double x = roi_min[0] + (bev_h > 1 ? double(row) / double(bev_h - 1) : 0.5) * (roi_max[0] - roi_min[0]);
      const double y = roi_min[1] + (bev_w > 1 ? double(col) / double(bev_w - 1) : 0.5) * (roi_max[1] - roi_min[1]);
      double mass = 0;
      int64_t tokens = 0;
      for (size_t c = 0; c < cameras.size(); ++c) {
        const auto& m = geometry[c].ego_to_cam;
        const double xc = m[0] * x + m[1] * y + m[2] * z + m[3], yc = m[4] * x + m[5] * y + m[6] * z + m[7];
        const double zc = m[8] * x + m[9] * y + m[10] * z + m[11];
        if (zc <= 0.1) continue;  // behind this camera
        const auto& k = geometry[c].k;
        const double u = (k[0] * xc + k[1] * yc) / zc + k[2];
        const int64_t column = int64_t(std::floor(u / double(patch)));
        const CameraTokens& t = cameras[c];
        if (column < 0 || column >= t.grid_w) continue;  // outside this image
        for (int64_t i = 0; i < t.grid_h; ++i) mass += w[(bev_w * row + col) * L + t.offset + i * t.grid_w + column];
        tokens += t.grid_h;
      }
      if (tokens == 0) continue;  // no camera sees this cell
      r.learned += mass;
      r.uniform += double(tokens) / double(keys);
      ++r.cells;
    }
  if (r.cells > 0) r.learned /= double(r.cells), r.uniform /= double(r.cells);
  return r;
}

std::vector<float> AttentionMaps::bev_to_camera(int64_t query, int64_t camera) const {
  const CameraTokens& c = cameras.at(size_t(camera));
  if (query < 0 || query >= bev_h * bev_w) throw std::invalid_argument("bev_to_camera: query out of range");
  const int64_t L = weights.size(1);
  const float* w = weights.data<float>();
  return std::vector<float>(w + query * L + c.offset, w + query * L + c.offset + c.grid_h * c.grid_w);
}

}  // namespace vigt::eval

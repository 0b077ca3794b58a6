#include "vigt/implicit_decoder.h"

#include <cmath>

#include "autograd/ops/ops.h"
#include "nn/init.h"

namespace vigt::model {

ImplicitDecoder::ImplicitDecoder(const ViGTConfig& c, Generator& gen) : roi_min(c.roi_min), roi_max(c.roi_max) {
  const int64_t F = c.implicit_f_channels, Wd = c.implicit_width, D = c.implicit_n_input_dims;
  zq_projection = register_module("zq_projection", std::make_shared<nn::Linear>(F, Wd, false, gen));
  q_projection = register_module("q_projection", std::make_shared<nn::Linear>(D, Wd, false, gen));
  dq_block = register_module_at("dq_predictor.0", std::make_shared<nn::ResidualFullyConnected>(Wd, gen));
  dq_head = register_module_at("dq_predictor.1", std::make_shared<nn::Linear>(Wd, 2, false, gen));
  nn::init::normal_(dq_head->weight, 0, 0.01, gen);
  query_projection = register_module_at("occ_predictor.query_projection", std::make_shared<nn::Linear>(D, Wd, true, gen));
  for (int64_t k = 0; k < c.implicit_num_blocks; ++k)
    feature_projections.push_back(register_module_at("occ_predictor.feature_projections." + std::to_string(k), std::make_shared<nn::Linear>(2 * F, Wd, true, gen)));
  for (int64_t k = 0; k < c.implicit_num_blocks; ++k)
    residuals.push_back(register_module_at("occ_predictor.residuals." + std::to_string(k), std::make_shared<nn::ResidualFullyConnected>(Wd, gen)));
  occupancy = register_module_at("occ_predictor.occupancy", std::make_shared<nn::Linear>(Wd, 1, true, gen));
  // After the default draw, so every other parameter keeps its initial value.
  if (c.occupancy_prior > 0) nn::init::constant_(occupancy->bias, std::log(c.occupancy_prior / (1 - c.occupancy_prior)));
}

Tensor ImplicitDecoder::normalize_queries(const Tensor& queries) const {
  const DType dtype = queries.dtype();
  const Device device = queries.device();
  const auto [lo, hi] = roi_constants_.get({dtype, device}, [&] {
    // float32 ROI constants (in f64 too), as the official buffers.
    Tensor l = from_vector({roi_min[0], roi_min[1], roi_min[2]}, {3}, dtype);
    Tensor h = from_vector({roi_max[0], roi_max[1], roi_max[2]}, {3}, dtype);
    if (dtype == DType::f64) { l = cast(cast(l, DType::f32), DType::f64); h = cast(cast(h, DType::f32), DType::f64); }
    return std::pair{on_device(l, device), on_device(h, device)};
  });
  // The difference is computed in the queries' dtype (5.4f - -1.0f in float32), as the official code.
  return clamp((queries - lo) / (hi - lo), 0.0, 1.0);                                   // [B, N, 3]
}

Tensor ImplicitDecoder::sample(const Tensor& bev, const Tensor& xy) {
  // grid (x -> W, y -> H) = (y_n, x_n) * 2 - 1: the official code swaps the two columns.
  Tensor grid = concat({narrow(xy, 2, 1, 1), narrow(xy, 2, 0, 1)}, 2) * 2.0 - 1.0;       // [B, N, 2]
  Tensor s = grid_sample(bev, unsqueeze(grid, 1), GridSamplePadding::border, /*align_corners=*/false);  // [B, F, 1, N]
  return permute(select(s, 2, 0), {0, 2, 1});                                           // [B, N, F]
}

Tensor ImplicitDecoder::forward(const Tensor& bev, const Tensor& queries, DecoderTrace* trace) const {
  Tensor qn = normalize_queries(queries);                                  // [B, N, 3]
  Tensor zq = sample(bev, narrow(qn, 2, 0, 2));                            // [B, N, F]
  Tensor h = q_projection->forward(qn) + zq_projection->forward(zq);       // [B, N, W]
  // dq_predictor: one ResFC block, then the offset head (no bias, no ReLU before it), fused
  // (autograd/ops/residual_fc_stack.h: the same values as dq_head(dq_block(h))).
  Tensor dq = residual_fc_stack(h, Tensor(), dq_block->fc1->weight, dq_block->fc1->bias, dq_block->fc2->weight,
                                dq_block->fc2->bias, dq_head->weight, Tensor(), /*relu_head=*/false);  // [B, N, 2]
  if (trace) trace->dq = dq;
  Tensor zr = sample(bev, narrow(qn, 2, 0, 2) + dq);                       // [B, N, F] (not clamped: border padding)
  Tensor f = concat({zq, zr}, 2);                                          // [B, N, 2F]
  Tensor net = query_projection->forward(qn);                              // [B, N, W]
  // The blocks' feature projections all read f: as one product f reads once (and under BF16 autocast is
  // cast once) instead of once per block; block k adds its own W columns. Same sums as five products.
  std::vector<Tensor> proj_w, proj_b, fc1_w, fc1_b, fc2_w, fc2_b;
  for (const auto& p : feature_projections) proj_w.push_back(p->weight), proj_b.push_back(p->bias);
  for (const auto& r : residuals) {
    fc1_w.push_back(r->fc1->weight), fc1_b.push_back(r->fc1->bias);
    fc2_w.push_back(r->fc2->weight), fc2_b.push_back(r->fc2->bias);
  }
  Tensor projected = linear(f, concat(proj_w, 0), concat(proj_b, 0));    // [B, N, blocks*W]
  // The occupancy predictor's blocks and head in one op: for each block k, net = residuals[k](net +
  // projected[..., kW:(k+1)W]); then occupancy(relu(net)). The [B, N, W] activations between its 21
  // layers stay inside the kernel.
  Tensor logits = residual_fc_stack(net, projected, concat(fc1_w, 0), concat(fc1_b, 0), concat(fc2_w, 0), concat(fc2_b, 0),
                                    occupancy->weight, occupancy->bias, /*relu_head=*/true);  // [B, N, 1]
  return select(logits, 2, 0);                                             // [B, N]
}

}  // namespace vigt::model

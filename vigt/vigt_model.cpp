#include "vigt/vigt_model.h"

#include "autograd/ops/ops.h"
#include "nn/init.h"

namespace vigt::model {

ViGT::ViGT(const ViGTConfig& c, uint64_t seed) : config(c) {
  Generator gen(seed);
  cam_encoder = register_module_at("model.encoder.cam_encoder", std::make_shared<ImageEncoder>(c, gen));
  projectors = register_module_at("model.encoder.latent_encoder.projectors", std::make_shared<nn::ModuleList<BevProjector>>());
  for (int64_t p = 0; p < c.cam2bev_num_layers; ++p) projectors->append(std::make_shared<BevProjector>(c, gen));
  dpt = register_module_at("model.encoder.latent_decoder.dpt", std::make_shared<DptHead>(c, gen));
  decoder = register_module_at("model.decoder", std::make_shared<ImplicitDecoder>(c, gen));
  if (c.camera_slot_embedding) {  // drawn last, so every release parameter keeps its initial value
    camera_slot_embed = register_parameter("camera_slot_embed", empty({kMaxCameraSlots, c.cam2bev_input_channels}));
    nn::init::trunc_normal_(camera_slot_embed, 0, c.camera_slot_embedding_init_std, -2, 2, gen);
  }
}

std::vector<CameraGrid> ViGT::camera_grids(const CameraSet& s) const {
  if (s.slots.size() != s.images.size())
    throw std::invalid_argument("ViGT::encode: the routing bias needs a slot per camera (CameraSet::slots, data::rig_slots)");
  const int64_t patch = config.backbone.patch_size;
  std::vector<CameraGrid> grids;
  for (size_t c = 0; c < s.images.size(); ++c) grids.push_back({s.slots[c], s.images[c].size(1) / patch, s.images[c].size(2) / patch});
  return grids;
}

Tensor ViGT::pad_sequences(const std::vector<Tensor>& seqs, Tensor* key_padding_mask) {
  int64_t lmax = 0;
  for (const Tensor& s : seqs) lmax = std::max(lmax, s.size(0));
  const int64_t B = int64_t(seqs.size()), E = seqs[0].size(1);
  std::vector<Tensor> rows;
  bool padded = false;
  Tensor mask = zeros({B, lmax}, DType::u8);  // filled here on the host, then moved to the tokens' device
  uint8_t* m = mask.data<uint8_t>();
  for (int64_t b = 0; b < B; ++b) {
    const int64_t len = seqs[b].size(0);
    Tensor s = seqs[b];
    if (len < lmax) {
      s = concat({s, zeros({lmax - len, E}, s.dtype(), s.device())}, 0);
      for (int64_t i = len; i < lmax; ++i) m[b * lmax + i] = 1;  // every position >= len
      padded = true;
    }
    rows.push_back(s);
  }
  if (key_padding_mask) *key_padding_mask = padded ? on_device(mask, seqs[0].device()) : Tensor();
  return stack(rows, 0);                                          // [B, Lmax, E]
}

CameraSet CameraSet::to(Device device) const {
  CameraSet s = *this;
  for (Tensor& im : s.images) im = on_device(im, device);
  return s;
}

CameraSet CameraSet::from_stacked(const Tensor& images, int64_t front_index) {
  if (images.dim() != 4) throw std::invalid_argument("CameraSet::from_stacked: expected [C, 3, H, W], got " + shape_str(images.shape()));
  CameraSet s;
  for (int64_t c = 0; c < images.size(0); ++c) s.images.push_back(select(images, 0, c));
  s.front_index = front_index;
  return s;
}

Tensor ViGT::encode(const std::vector<CameraSet>& batch, EncodeTrace* trace) const {
  if (batch.empty()) throw std::invalid_argument("ViGT::encode: empty batch");
  const int64_t n_layers = int64_t(config.intermediate_layers.size());
  // Per tapped layer, per sample: that sample's cameras' tokens in one sequence [sum L_c, E].
  std::vector<std::vector<Tensor>> per_layer(n_layers);
  std::vector<Tensor> camera_cls;  // per sample [C, E]: each camera's CLS of the last tapped layer
  std::vector<std::vector<CameraGrid>> layout;  // per sample, its cameras in token order (the routing bias reads it)
  for (const CameraSet& s : batch) {
    const int64_t C = int64_t(s.images.size());
    if (C == 0) throw std::invalid_argument("ViGT::encode: a sample without cameras");
    if (s.front_index >= C) throw std::invalid_argument("ViGT::encode: front_index out of range");
    for (const Tensor& im : s.images)
      if (im.dim() != 3 || im.size(0) != 3) throw std::invalid_argument("ViGT::encode: each image must be [3, H, W], got " + shape_str(im.shape()));
    // Cameras of one size run through the ViT together (each still its own sequence).
    std::vector<std::vector<int64_t>> groups;
    for (int64_t c = 0; c < C; ++c) {
      bool placed = false;
      for (auto& g : groups)
        if (s.images[g[0]].shape() == s.images[c].shape()) { g.push_back(c); placed = true; break; }
      if (!placed) groups.push_back({c});
    }
    std::vector<std::vector<Tensor>> cam_tokens(n_layers, std::vector<Tensor>(C));  // [layer][camera] -> [L_c, E]
    for (const auto& g : groups) {
      std::vector<Tensor> imgs;
      int64_t front = -1;
      for (size_t k = 0; k < g.size(); ++k) {
        imgs.push_back(s.images[g[k]]);
        if (g[k] == s.front_index) front = int64_t(k);
      }
      Tensor stacked = stack(imgs, 0);                                            // [C_g, 3, H, W]
      if (trace) trace->tokens_in.push_back(cam_encoder->prepare_tokens(stacked, front));
      CameraTaps taps = cam_encoder->forward(stacked, front);                     // per layer [C_g, L, E]
      for (int64_t l = 0; l < n_layers; ++l)
        for (size_t k = 0; k < g.size(); ++k) cam_tokens[l][g[k]] = select(taps.layers[l], 0, int64_t(k));  // [L, E]
    }
    for (int64_t l = 0; l < n_layers; ++l) per_layer[l].push_back(C == 1 ? cam_tokens[l][0] : concat(cam_tokens[l], 0));  // [sum L_c, E]
    if (config.projector_routing_bias) {
      layout.push_back(camera_grids(s));
      for (int64_t c = 0; c < C; ++c)
        if (layout.back()[size_t(c)].grid_h * layout.back()[size_t(c)].grid_w + 1 != cam_tokens[0][c].size(0))
          throw std::logic_error("ViGT::encode: camera " + std::to_string(c) + "'s tokens are not its patch grid and a CLS token");
    }
    if (camera_slot_embed.defined()) {
      if (int64_t(s.slots.size()) != C)
        throw std::invalid_argument("ViGT::encode: the camera-slot embedding needs a slot per camera (CameraSet::slots, data::rig_slots)");
      // Each camera's slot row repeated over its tokens, by views of the embedding: an index tensor
      // would be a host->device copy, which waits for the GPU to finish the encoder.
      std::vector<Tensor> rows;
      for (int64_t c = 0; c < C; ++c) {
        if (s.slots[c] < 0 || s.slots[c] >= kMaxCameraSlots)
          throw std::invalid_argument("ViGT::encode: camera slot " + std::to_string(s.slots[c]) + " outside [0, " + std::to_string(kMaxCameraSlots) + ")");
        rows.push_back(expand(narrow(camera_slot_embed, 0, s.slots[c], 1), {cam_tokens[0][c].size(0), camera_slot_embed.size(1)}));  // [L_c, E]
      }
      Tensor slot_rows = C == 1 ? rows[0] : concat(rows, 0);                        // [sum L_c, E]
      for (int64_t l = 0; l < n_layers; ++l) per_layer[l].back() = add(per_layer[l].back(), slot_rows);               // [sum L_c, E]
    }
    if (config.camera_token_queries) {
      std::vector<Tensor> cls;
      for (int64_t c = 0; c < C; ++c) cls.push_back(narrow(cam_tokens[n_layers - 1][c], 0, cam_tokens[n_layers - 1][c].size(0) - 1, 1));  // [1, E]
      camera_cls.push_back(concat(cls, 0));                                      // [C, E]
    }
  }
  // The release's camera-token queries: each camera's normed CLS of the last tapped layer (the
  // last row of its tokens), chained through the projectors (parity only: they change nothing).
  Tensor camera_tokens;
  if (config.camera_token_queries) {
    std::vector<Tensor> per_sample;
    for (size_t b = 0; b < batch.size(); ++b) {
      if (batch[b].images.size() != batch[0].images.size())
        throw std::invalid_argument("ViGT::encode: camera_token_queries needs the same camera count in every sample (as the release's torch.stack)");
      per_sample.push_back(camera_cls[b]);                                       // [C, E]
    }
    camera_tokens = stack(per_sample, 0);                                        // [B, C, E]
  }
  std::vector<Tensor> bev_tokens;
  const int64_t Q = config.cam2bev_bev_shape[0] * config.cam2bev_bev_shape[1];
  for (int64_t l = 0; l < n_layers; ++l) {
    Tensor mask;
    Tensor kv = pad_sequences(per_layer[l], &mask);                             // [B, Lmax, E]
    if (trace) { trace->kv.push_back(kv); trace->key_padding_mask = mask; }
    Tensor out = (*projectors)[l].forward(kv, mask, camera_tokens, layout);     // [B, Q (+ C), E]
    if (camera_tokens.defined()) {
      camera_tokens = narrow(out, 1, Q, out.size(1) - Q);                        // [B, C, E] to the next projector
      out = narrow(out, 1, 0, Q);                                                // [B, Q, E]
    }
    bev_tokens.push_back(out);
  }
  if (trace) trace->bev_tokens = bev_tokens;
  return dpt->forward(bev_tokens);                                              // [B, F, Ho, Wo]
}

Tensor ViGT::decode(const Tensor& bev, const Tensor& queries, DecoderTrace* trace) const {
  if (queries.dim() != 3 || queries.size(2) != 3 || queries.size(0) != bev.size(0))
    throw std::invalid_argument("ViGT::decode: queries must be [B, N, 3] with B = " + std::to_string(bev.size(0)) + ", got " + shape_str(queries.shape()));
  return decoder->forward(bev, queries, trace);
}

Tensor ViGT::occupancy(const Tensor& bev, const Tensor& queries) const {
  Tensor p = sigmoid(decode(bev, queries));                                     // [B, N]
  Tensor x = select(queries, 2, 0), y = select(queries, 2, 1);
  Tensor in_ego = mul(mul(to_dtype(gt(x, -1.0), p.dtype()), to_dtype(lt(x, 3.5), p.dtype())), to_dtype(lt(abs(y), 1.0), p.dtype()));
  return where(gt(in_ego, 0.5), zeros({}, p.dtype(), p.device()), p);                       // [B, N]
}

}  // namespace vigt::model

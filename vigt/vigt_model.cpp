#include "vigt/vigt_model.h"

#include "autograd/ops/ops.h"

namespace vigt::model {

ViGT::ViGT(const ViGTConfig& c, uint64_t seed) : config(c) {
  Generator gen(seed);
  cam_encoder = register_module_at("model.encoder.cam_encoder", std::make_shared<ImageEncoder>(c, gen));
  projectors = register_module_at("model.encoder.latent_encoder.projectors", std::make_shared<nn::ModuleList<BevProjector>>());
  for (int64_t p = 0; p < c.cam2bev_num_layers; ++p) projectors->append(std::make_shared<BevProjector>(c, gen));
  dpt = register_module_at("model.encoder.latent_decoder.dpt", std::make_shared<DptHead>(c, gen));
  decoder = register_module_at("model.decoder", std::make_shared<ImplicitDecoder>(c, gen));
}

Tensor ViGT::pad_sequences(const std::vector<Tensor>& seqs, Tensor* key_padding_mask) {
  int64_t lmax = 0;
  for (const Tensor& s : seqs) lmax = std::max(lmax, s.size(0));
  const int64_t B = int64_t(seqs.size()), E = seqs[0].size(1);
  std::vector<Tensor> rows;
  bool padded = false;
  Tensor mask = zeros({B, lmax}, DType::u8);
  uint8_t* m = mask.data<uint8_t>();
  for (int64_t b = 0; b < B; ++b) {
    const int64_t len = seqs[b].size(0);
    Tensor s = seqs[b];
    if (len < lmax) {
      s = concat({s, zeros({lmax - len, E}, s.dtype())}, 0);
      for (int64_t i = len; i < lmax; ++i) m[b * lmax + i] = 1;  // every position >= len
      padded = true;
    }
    rows.push_back(s);
  }
  if (key_padding_mask) *key_padding_mask = padded ? mask : Tensor();
  return stack(rows, 0);                                          // [B, Lmax, E]
}

Tensor ViGT::encode(const std::vector<CameraSet>& batch, EncodeTrace* trace) const {
  if (batch.empty()) throw std::invalid_argument("ViGT::encode: empty batch");
  const int64_t n_layers = int64_t(config.intermediate_layers.size()), E = config.backbone.embed_dim;
  // Per tapped layer, per sample: that sample's cameras' tokens in one sequence [C*L, E].
  std::vector<std::vector<Tensor>> per_layer(n_layers);
  for (const CameraSet& s : batch) {
    if (s.images.dim() != 4 || s.images.size(1) != 3)
      throw std::invalid_argument("ViGT::encode: images must be [cameras, 3, H, W], got " + shape_str(s.images.shape()));
    if (s.front_index >= s.images.size(0)) throw std::invalid_argument("ViGT::encode: front_index out of range");
    if (trace) trace->tokens_in.push_back(cam_encoder->prepare_tokens(s.images, s.front_index));
    CameraTaps taps = cam_encoder->forward(s.images, s.front_index);            // per layer [C, L, E]
    for (int64_t l = 0; l < n_layers; ++l) per_layer[l].push_back(reshape(taps.layers[l], {-1, E}));  // [C*L, E]
  }
  std::vector<Tensor> bev_tokens;
  for (int64_t l = 0; l < n_layers; ++l) {
    Tensor mask;
    Tensor kv = pad_sequences(per_layer[l], &mask);                             // [B, Lmax, E]
    if (trace) { trace->kv.push_back(kv); trace->key_padding_mask = mask; }
    bev_tokens.push_back((*projectors)[l].forward(kv, mask));                   // [B, Q, E]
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
  return where(gt(in_ego, 0.5), zeros({}, p.dtype()), p);                       // [B, N]
}

}  // namespace vigt::model

#include "vigt/config.h"

#include <climits>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <stdexcept>
#include <type_traits>

namespace vigt::model {

namespace {
using nlohmann::json;

// nlohmann converts a JSON float to an integer with a plain cast: undefined behaviour when out of
// range ("depth": 1e300) and a silent truncation otherwise ("depth": 2.5). So every number that lands
// in an integer setting must be a JSON integer that fits in int64.
template <typename T>
struct IntegerLeaf : std::bool_constant<std::is_integral_v<T> && !std::is_same_v<T, bool>> {};
template <typename T>
struct IntegerLeaf<std::vector<T>> : IntegerLeaf<T> {};
template <typename T, size_t N>
struct IntegerLeaf<std::array<T, N>> : IntegerLeaf<T> {};

bool integers_fit(const json& v) {
  if (v.is_array()) {
    for (const json& e : v)
      if (!integers_fit(e)) return false;
    return true;
  }
  if (v.is_number_float()) return false;
  if (v.is_number_unsigned()) return v.get<uint64_t>() <= uint64_t(INT64_MAX);
  return true;  // a signed integer, or not a number at all (nlohmann's type error reports that)
}

struct Reader {
  const json& obj;
  std::string where;
  std::set<std::string> used;

  template <typename T>
  void get(const char* key, T& out) {
    if (!obj.is_object()) throw std::runtime_error(where + ": must be a JSON object, not a JSON " + obj.type_name());
    used.insert(key);
    if (!obj.contains(key)) return;
    if constexpr (IntegerLeaf<T>::value)
      if (!integers_fit(obj.at(key))) throw std::runtime_error(where + "." + key + ": " + obj.at(key).dump() + " is not an integer (or not one that fits in 64 bits)");
    try {
      out = obj.at(key).get<T>();
    } catch (const json::exception& e) {
      throw std::runtime_error(where + "." + key + ": " + e.what());
    }
  }
  void ignore(const char* key) { used.insert(key); }
  void finish() const {
    for (auto it = obj.begin(); it != obj.end(); ++it)
      if (!used.count(it.key())) throw std::runtime_error(where + ": unknown key '" + it.key() + "'");
  }
};
}  // namespace

ViGTConfig ViGTConfig::from_file(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path + ": cannot open the config file");
  std::stringstream ss;
  ss << in.rdbuf();
  return from_json_text(ss.str(), path);
}

namespace {
ViGTConfig parse_config(const std::string& text, const std::string& source) {
  json root;
  try {
    root = json::parse(text);
  } catch (const json::exception& e) {
    throw std::runtime_error(source + ": not valid JSON: " + e.what());
  }
  if (!root.is_object()) throw std::runtime_error(source + ": the config must be a JSON object");
  ViGTConfig c;
  if (root.contains("name")) c.name = root["name"].get<std::string>();
  if (root.contains("image_short_side")) c.image_short_side = root["image_short_side"].get<int64_t>();
  if (root.contains("camera_token_queries")) c.camera_token_queries = root["camera_token_queries"].get<bool>();
  if (root.contains("camera_slot_embedding")) c.camera_slot_embedding = root["camera_slot_embedding"].get<bool>();
  if (root.contains("camera_slot_embedding_init_std")) c.camera_slot_embedding_init_std = root["camera_slot_embedding_init_std"].get<double>();
  if (root.contains("projector_routing_bias")) c.projector_routing_bias = root["projector_routing_bias"].get<bool>();
  if (root.contains("occupancy_prior")) c.occupancy_prior = root["occupancy_prior"].get<double>();
  if (root.contains("projector_routing_bins")) c.projector_routing_bins = root["projector_routing_bins"].get<int64_t>();
  if (root.contains("vigt_hf_config")) {
    Reader r{root["vigt_hf_config"], source + ": vigt_hf_config", {}};
    r.ignore("backbone_model_name");
    r.get("intermediate_layers", c.intermediate_layers);
    r.get("add_cls_tokens", c.add_cls_tokens);
    r.get("cam2bev_num_layers", c.cam2bev_num_layers);
    r.get("cam2bev_input_channels", c.cam2bev_input_channels);
    r.get("cam2bev_feature_size", c.cam2bev_feature_size);
    r.get("cam2bev_bev_shape", c.cam2bev_bev_shape);
    r.get("cam2bev_use_sa", c.cam2bev_use_sa);
    r.get("dpt_input_channels", c.dpt_input_channels);
    r.get("dpt_output_channels", c.dpt_output_channels);
    r.get("dpt_out_channels", c.dpt_out_channels);
    r.get("dpt_original_shape", c.dpt_original_shape);
    r.get("dpt_output_shape", c.dpt_output_shape);
    r.get("dpt_pos_embed", c.dpt_pos_embed);
    r.get("implicit_f_channels", c.implicit_f_channels);
    r.get("implicit_width", c.implicit_width);
    r.get("implicit_num_blocks", c.implicit_num_blocks);
    r.ignore("implicit_sampling_mode");
    r.get("implicit_n_input_dims", c.implicit_n_input_dims);
    r.get("roi_min", c.roi_min);
    r.get("roi_max", c.roi_max);
    r.finish();
  }
  if (root.contains("backbone_constructor")) {
    Reader r{root["backbone_constructor"], source + ": backbone_constructor", {}};
    BackboneConfig& b = c.backbone;
    r.get("img_size", b.img_size);
    r.get("patch_size", b.patch_size);
    r.get("embed_dim", b.embed_dim);
    r.get("depth", b.depth);
    r.get("num_heads", b.num_heads);
    r.get("mlp_ratio", b.mlp_ratio);
    r.get("init_values", b.init_values);
    r.get("interpolate_offset", b.interpolate_offset);
    r.get("ln_eps", b.ln_eps);
    r.get("conv_stem", b.conv_stem);
    r.get("pos_embed_init_std", b.pos_embed_init_std);
    // Constructor arguments that this implementation fixes (checked in validate()).
    int64_t zero = 0;
    double zero_d = 0.0;
    bool flag = true, no_flag = false;
    r.get("block_chunks", zero);
    r.get("num_register_tokens", zero);
    r.get("drop_path_rate", zero_d);
    r.get("interpolate_antialias", no_flag);
    r.get("qkv_bias", flag);
    r.get("proj_bias", flag);
    r.get("ffn_bias", flag);
    if (zero != 0 || zero_d != 0.0 || no_flag || !flag)
      throw std::runtime_error(source + ": backbone_constructor asks for registers, block chunks, drop-path, antialiased pos-embed or bias-free layers, which this implementation does not build");
    for (const char* k : {"cls", "block_fn", "ffn_layer"}) r.ignore(k);
    r.finish();
  }
  if (root.contains("projector_heads_override")) {
    const json& o = root["projector_heads_override"];
    c.projector_heads = {o.at("attn_1").get<int64_t>(), o.at("attn_2").get<int64_t>()};
  }
  c.validate(source);
  return c;
}
}  // namespace

ViGTConfig ViGTConfig::from_json_text(const std::string& text, const std::string& source) {
  try {
    // The integer settings outside the Reader-checked sections (see integers_fit); parse_config
    // parses the text again, which costs nothing next to building a model.
    const json root = json::parse(text, nullptr, /*allow_exceptions=*/false);
    if (root.is_object()) {
      if (root.contains("image_short_side") && !integers_fit(root.at("image_short_side")))
        throw std::runtime_error(source + ": image_short_side: " + root.at("image_short_side").dump() + " is not an integer that fits in 64 bits");
      if (root.contains("projector_heads_override") && root.at("projector_heads_override").is_object())
        for (const auto& [k, v] : root.at("projector_heads_override").items())
          if (!integers_fit(v)) throw std::runtime_error(source + ": projector_heads_override." + k + ": " + v.dump() + " is not an integer that fits in 64 bits");
    }
    return parse_config(text, source);
  } catch (const json::exception& e) {
    // A value of the wrong JSON type outside the checked sections (e.g. "name": 3, or
    // "projector_heads_override": []): nlohmann's message says what, this adds where.
    throw std::runtime_error(source + ": " + e.what());
  }
}

void ViGTConfig::validate(const std::string& source) const {
  auto fail = [&](const std::string& what) { throw std::runtime_error(source + ": " + what); };
  const BackboneConfig& b = backbone;
  if (!(b.pos_embed_init_std > 0 && b.pos_embed_init_std < 10)) fail("backbone pos_embed_init_std must be in (0, 10)");
  if (!(occupancy_prior >= 0 && occupancy_prior < 1)) fail("occupancy_prior must be in [0, 1) (0: the default initialisation)");
  if (!(camera_slot_embedding_init_std > 0 && camera_slot_embedding_init_std < 10)) fail("camera_slot_embedding_init_std must be in (0, 10)");
  if (projector_routing_bins < 1 || projector_routing_bins > 64) fail("projector_routing_bins must be in [1, 64]");
  if (projector_routing_bias && camera_token_queries) fail("projector_routing_bias does not take camera_token_queries (the prior has no row for them)");
  // Sizes first: the divisibility checks below must not divide by zero.
  for (const auto& [what, v] : {std::pair<const char*, int64_t>{"backbone img_size", b.img_size}, {"backbone patch_size", b.patch_size},
                                {"backbone embed_dim", b.embed_dim}, {"backbone depth", b.depth}, {"backbone num_heads", b.num_heads},
                                {"cam2bev_num_layers", cam2bev_num_layers}, {"cam2bev_feature_size", cam2bev_feature_size},
                                {"cam2bev_bev_shape[0]", cam2bev_bev_shape[0]}, {"cam2bev_bev_shape[1]", cam2bev_bev_shape[1]},
                                {"dpt_output_channels", dpt_output_channels}, {"dpt_out_channels[0]", dpt_out_channels[0]},
                                {"dpt_out_channels[1]", dpt_out_channels[1]}, {"dpt_out_channels[2]", dpt_out_channels[2]},
                                {"dpt_out_channels[3]", dpt_out_channels[3]}, {"dpt_output_shape[0]", dpt_output_shape[0]},
                                {"dpt_output_shape[1]", dpt_output_shape[1]}, {"implicit_width", implicit_width},
                                {"implicit_num_blocks", implicit_num_blocks}, {"image_short_side", image_short_side}})
    if (v <= 0) fail(std::string(what) + " must be positive, not " + std::to_string(v));
  if (!(b.mlp_ratio > 0 && std::isfinite(b.mlp_ratio))) fail("backbone mlp_ratio must be a positive number");
  if (!(b.ln_eps > 0 && std::isfinite(b.ln_eps))) fail("backbone ln_eps must be a positive number");
  for (int i = 0; i < 3; ++i)
    if (!std::isfinite(roi_min[i]) || !std::isfinite(roi_max[i])) fail("roi_min and roi_max must be finite");
  if (b.embed_dim % b.num_heads) fail("backbone embed_dim must be divisible by num_heads");
  if (b.img_size % b.patch_size) fail("backbone img_size must be a multiple of patch_size");
  if (!b.conv_stem.empty()) {
    if (b.conv_stem.size() > 6) fail("backbone conv_stem: at most 6 stride-2 layers (a stride of 64)");
    if (b.patch_size != (int64_t(1) << b.conv_stem.size()))
      fail("backbone conv_stem: " + std::to_string(b.conv_stem.size()) + " stride-2 layers make a stride of " +
           std::to_string(int64_t(1) << b.conv_stem.size()) + ", so patch_size must be that, not " + std::to_string(b.patch_size));
    for (int64_t ch : b.conv_stem)
      if (ch <= 0) fail("backbone conv_stem channels must be positive, not " + std::to_string(ch));
  }
  if (int64_t(intermediate_layers.size()) != cam2bev_num_layers) fail("intermediate_layers must list cam2bev_num_layers layers");
  for (int64_t l : intermediate_layers)
    if (l < 0 || l >= b.depth) fail("intermediate layer " + std::to_string(l) + " outside the backbone depth");
  if (cam2bev_input_channels != b.embed_dim) fail("cam2bev_input_channels must equal the backbone embed_dim");
  for (int64_t h : projector_heads)
    if (h <= 0 || cam2bev_feature_size % h) fail("projector heads must divide cam2bev_feature_size");
  if (dpt_input_channels != cam2bev_feature_size) fail("dpt_input_channels must equal cam2bev_feature_size");
  if (dpt_original_shape != cam2bev_bev_shape) fail("dpt_original_shape must equal cam2bev_bev_shape");
  if (dpt_output_shape[0] % 4 || dpt_output_shape[1] % 4) fail("dpt_output_shape must be a multiple of the fake patch size 4");
  if (implicit_f_channels != dpt_output_channels) fail("implicit_f_channels must equal dpt_output_channels");
  if (implicit_n_input_dims != 3) fail("implicit_n_input_dims must be 3 (x, y, z)");
  for (int i = 0; i < 3; ++i)
    if (!(roi_min[i] < roi_max[i])) fail("roi_min must be below roi_max");
  if (dpt_pos_embed) {
    for (int64_t oc : dpt_out_channels) if (oc % 4) fail("dpt_out_channels must be multiples of 4 for the sin-cos embedding");
    if (dpt_output_channels % 4) fail("dpt_output_channels must be a multiple of 4 for the sin-cos embedding");
  }
}

}  // namespace vigt::model

// Parity with the official PyTorch implementation: the model is built from the fixture's own
// config.json, loaded with the official weights by their official names, run on the fixture's
// inputs, and every stored tensor is compared - forward activations, logits, loss, and the
// gradient of the loss w.r.t. every parameter and the input images.
//
// Tolerances come from the fixture's noise floor (noise_floor.json: how far the official float32
// run is from its own float64 run). Our float32 run differs from theirs by rounding order alone,
// so each tensor must be within kNoiseMultiple times that floor, measured the same way (error over
// the largest reference magnitude), with an absolute floor of a few float32 epsilons for tensors
// whose floor is 0 (the float32 islands). The README suggests 4-10x; we take 10.
#include <doctest/doctest.h>

#include <cmath>
#include <iomanip>
#include <fstream>
#include <nlohmann/json.hpp>

#include "autograd/ops/ops.h"
#include "tensor/safetensors.h"
#include "tests/shared_path.h"
#include "vigt/vigt_model.h"

using namespace vigt;
using namespace vigt::model;

namespace {

constexpr double kNoiseMultiple = 10.0;
constexpr double kFloorEps = 4 * 1.1920929e-07;

struct Fixture {
  std::filesystem::path dir = test::shared_path("fixtures/official-micro");
  nlohmann::json config_json, noise;
  ViGTConfig config;
  SafetensorsFile weights = SafetensorsFile::open((dir / "weights.safetensors").string());
  SafetensorsFile io = SafetensorsFile::open((dir / "io.safetensors").string());

  Fixture() {
    std::ifstream(dir / "config.json") >> config_json;
    std::ifstream(dir / "noise_floor.json") >> noise;
    config = ViGTConfig::from_file((dir / "config.json").string());
  }

  // The noise floor's "max err / max abs ref" for a tensor (or its group).
  double floor_of(const std::string& name) const {
    const auto& pt = noise["per_tensor"];
    if (pt.contains(name)) return pt[name][0].get<double>();
    throw std::runtime_error("noise_floor.json has no entry for " + name);
  }
  double rel_l2_floor_of(const std::string& name) const { return noise["per_tensor"][name][1].get<double>(); }

  std::unique_ptr<ViGT> model() const {
    auto m = std::make_unique<ViGT>(config, 0);
    std::map<std::string, Tensor> state;
    for (const std::string& n : weights.names()) state[n] = weights.get(n);
    m->load_state_dict(state, weights.path());
    for (const auto& f : config_json["frozen_parameters"]) m->freeze(f.get<std::string>());
    return m;
  }
};

// max |a - b| / max |b|, the noise floor's own measure.
double err_over_max(const Tensor& a, const Tensor& b) {
  const auto x = to_vector(a), y = to_vector(b);
  double err = 0, mx = 0;
  for (size_t i = 0; i < x.size(); ++i) {
    err = std::max(err, std::abs(x[i] - y[i]));
    mx = std::max(mx, std::abs(y[i]));
  }
  return mx > 0 ? err / mx : err;
}

double rel_l2(const Tensor& a, const Tensor& b) {
  const auto x = to_vector(a), y = to_vector(b);
  double num = 0, den = 0;
  for (size_t i = 0; i < x.size(); ++i) { num += (x[i] - y[i]) * (x[i] - y[i]); den += y[i] * y[i]; }
  return den > 0 ? std::sqrt(num / den) : std::sqrt(num);
}

void check_against(const Fixture& f, const Tensor& ours, const std::string& name, const Shape& expect_shape = {}) {
  Tensor ref = f.io.get(name);
  Tensor mine = ours;
  if (!expect_shape.empty()) mine = reshape(contiguous(ours), expect_shape);
  REQUIRE_MESSAGE(mine.shape() == ref.shape(), name << ": shape " << shape_str(mine.shape()) << " vs " << shape_str(ref.shape()));
  const double e = err_over_max(mine, ref);
  const double tol = std::max(kNoiseMultiple * f.floor_of(name), kFloorEps);
  MESSAGE(name << ": error/max " << e << " (noise floor " << f.floor_of(name) << ", tolerance " << tol << ")");
  CHECK_MESSAGE(e <= tol, name << ": error/max " << e << " > " << tol << " (noise floor " << f.floor_of(name) << ")");
}

struct Run {
  std::unique_ptr<ViGT> model;
  Tensor images, queries, labels, bev, logits, loss;
  EncodeTrace trace;
  DecoderTrace dtrace;
};

Run run_forward(const Fixture& f, bool with_image_grad, const Tensor& queries = Tensor()) {
  Run r;
  r.model = f.model();
  r.images = contiguous_copy(f.io.get("images_norm"));                      // [6, 3, 56, 99]
  r.images = clone(r.images);
  if (with_image_grad) r.images.set_requires_grad();
  r.queries = queries.defined() ? queries : unsqueeze(clone(f.io.get("queries")), 0);  // [1, 4096, 3]
  r.labels = cast(f.io.get("labels"), DType::f32);                            // [4096]
  const int64_t front = f.config_json["front_camera_idx"].get<int64_t>();
  r.bev = r.model->encode({CameraSet::from_stacked(r.images, front)}, &r.trace);            // [1, 16, 32, 32]
  r.logits = r.model->decode(r.bev, r.queries, &r.dtrace);                    // [1, 4096]
  r.loss = binary_cross_entropy_with_logits(select(r.logits, 0, 0), r.labels);
  return r;
}

// The decoder's second sample reads the BEV at qn + dq with bilinear weights, whose derivative in the
// sample position jumps where the position crosses a texel centre (the 2x2 cell changes) or the
// clamped border. A query whose position lies within float32 rounding of such a kink has its side
// decided by rounding: the official float32 run and ours may land on different sides, and then that
// one query's position gradient differs by a whole texel difference, which reaches every gradient
// upstream of dq (the fixture has such a query: ours at 6.0 texels with the AVX-512 GELU, 5.999998
// with libm's; every image-encoder gradient then differs by ~2e-3 relative L2, i.e. 1/4096 of the
// loss). So: find the queries whose offset sample is on the other side of a kink from the official
// one (computed from the official dq with grid_sample's own float32 formula) while within the
// forward tolerance of it, and move each by 1e-4 texel (a fraction 1e-4 of a texel of its own
// contribution: far below the tolerance) onto the official side. Queries elsewhere are untouched.
struct KinkFlip {
  int64_t query, axis;
  float ours, theirs;
};

// grid_sample's source coordinate (align_corners = False) of a normalised position, in float32
// exactly as the official code forms it: grid = 2 (qn + dq) - 1, c = ((grid + 1) size - 1) / 2.
float texel_coordinate(float qn, float dq, int64_t size) {
  const float g = (qn + dq) * 2.0f - 1.0f;
  return ((g + 1.0f) * float(size) - 1.0f) / 2.0f;
}

// Which 2x2 cell (or clamped border) a coordinate falls in: the piece of the piecewise-linear sample.
int64_t kink_piece(float c, int64_t size) {
  if (c <= 0.0f) return -1;
  if (c >= float(size - 1)) return size;
  return int64_t(std::floor(c));
}

std::vector<KinkFlip> kink_flips(const Fixture& f, const Run& r) {
  const Tensor qn = contiguous(r.model->decoder->normalize_queries(r.queries));  // [1, N, 3]
  const auto q = to_vector(qn), ours = to_vector(contiguous(r.dtrace.dq)), theirs = to_vector(f.io.get("decoder/dq"));
  const int64_t n = r.queries.size(1);
  // x_n indexes H (bev dim 2), y_n indexes W (bev dim 3).
  const int64_t sizes[2] = {r.bev.size(2), r.bev.size(3)};
  std::vector<KinkFlip> flips;
  for (int64_t i = 0; i < n; ++i)
    for (int64_t a = 0; a < 2; ++a) {
      const float c_ours = texel_coordinate(float(q[i * 3 + a]), float(ours[i * 2 + a]), sizes[a]);
      const float c_theirs = texel_coordinate(float(q[i * 3 + a]), float(theirs[i * 2 + a]), sizes[a]);
      if (kink_piece(c_ours, sizes[a]) != kink_piece(c_theirs, sizes[a])) flips.push_back({i, a, c_ours, c_theirs});
    }
  return flips;
}

// The queries with every flipped offset sample moved 1e-4 texel past the kink onto the official side.
Tensor queries_on_official_side(const Fixture& f, const Run& r, const std::vector<KinkFlip>& flips) {
  Tensor q = clone(r.queries);  // [1, N, 3]
  float* qp = q.data<float>();
  const int64_t sizes[2] = {r.bev.size(2), r.bev.size(3)};
  const auto& roi_min = f.config.roi_min;
  const auto& roi_max = f.config.roi_max;
  for (const KinkFlip& k : flips) {
    const int64_t size = sizes[k.axis];
    const int64_t piece = kink_piece(k.theirs, size);
    // The kink between the two pieces, and the direction from ours to theirs.
    const float kink = piece < 0 ? 0.0f : piece >= size ? float(size - 1) : k.theirs > k.ours ? std::floor(k.theirs) : std::floor(k.theirs) + 1.0f;
    const float dir = k.theirs > k.ours ? 1.0f : -1.0f;
    const float move_texels = (kink - k.ours) + dir * 1e-4f;
    // d texel / d query = size / ROI extent (dq's own dependence on the query is ~0.01 of that).
    qp[k.query * 3 + k.axis] += move_texels * float((roi_max[k.axis] - roi_min[k.axis]) / double(size));
  }
  return q;
}

}  // namespace

TEST_CASE("parity/forward: every activation within the noise floor") {
  Fixture f;
  Run r = run_forward(f, false);
  const ViGT& m = *r.model;
  check_against(f, interpolate_bilinear_antialias(narrow(r.images, 0, 0, 1), {56, 98}), "vit/input_resized_cam0", {3, 56, 98});
  check_against(f, m.cam_encoder->backbone->interpolate_pos_encoding(4, 7), "vit/pos_embed_interp");
  check_against(f, r.trace.tokens_in[0], "vit/tokens_in");
  for (int l = 0; l < 4; ++l) check_against(f, r.trace.kv[l], "vit/layer" + std::to_string(l), {6, 29, 64});
  for (int p = 0; p < 4; ++p) check_against(f, r.trace.bev_tokens[p], "proj/bev" + std::to_string(p), {16, 64});
  check_against(f, m.dpt->resize_level_tokens(r.trace.bev_tokens[0]), "dpt/in0", {64, 64});
  check_against(f, r.bev, "dpt/out", {16, 32, 32});
  check_against(f, r.dtrace.dq, "decoder/dq", {4096, 2});
  check_against(f, r.logits, "decoder/logits", {4096});
  check_against(f, m.occupancy(r.bev, r.queries), "occupancy/probs", {4096});
  check_against(f, r.loss, "loss");
  CHECK_FALSE(r.trace.key_padding_mask.defined());  // one sample: nothing padded
}

TEST_CASE("parity/backward: the gradient of every parameter and of the images") {
  Fixture f;
  Run r = run_forward(f, true);
  if (const auto flips = kink_flips(f, r); !flips.empty()) {
    for (const KinkFlip& k : flips) {
      MESSAGE("query " << k.query << " axis " << k.axis << ": offset sample at texel " << std::setprecision(9) << k.ours << ", official " << k.theirs
                       << " (other side of a kink): moved onto the official side");
      // Only rounding may decide the side: a real dq error is caught by the forward test.
      REQUIRE(std::abs(k.ours - k.theirs) <= 1e-3f);
    }
    r = run_forward(f, true, queries_on_official_side(f, r, flips));
    REQUIRE_MESSAGE(kink_flips(f, r).empty(), "the moved queries still sample on the other side of a kink");
  }
  backward(r.loss);
  // Gradients are compared by relative L2 against 10x their noise floor (README: elementwise
  // error is meaningless near the many near-zero entries). The key-bias thirds of every
  // attention have a mathematically zero gradient (softmax is shift invariant per query): the
  // stored ~1e-10 values are noise, so those slices are checked against an absolute bound.
  int compared = 0;
  double worst_ratio = 0;  // the largest gradient error in units of its noise floor
  for (auto& [name, p] : r.model->named_parameters()) {
    const std::string key = "grad/" + name;
    if (!p.requires_grad()) {
      CHECK_MESSAGE(!f.io.contains(key), name << " is frozen here but has an official gradient");
      continue;
    }
    REQUIRE_MESSAGE(f.io.contains(key), "no official gradient for " << name);
    REQUIRE_MESSAGE(p.grad().defined(), name << " got no gradient");
    Tensor ref = f.io.get(key), mine = p.grad();
    const bool key_bias = name.find("in_proj_bias") != std::string::npos || name.find("attn.qkv.bias") != std::string::npos;
    if (key_bias) {
      const int64_t E = ref.size(0) / 3;
      Tensor ref_k = narrow(ref, 0, E, E), mine_k = narrow(mine, 0, E, E);
      const double scale = std::max(1e-12, to_vector(max(abs(ref))).at(0));
      CHECK_MESSAGE(to_vector(max(abs(mine_k))).at(0) <= 1e-5 * scale + 1e-9, name << ": key-bias gradient is not ~0");
      (void)ref_k;
      ref = concat({narrow(ref, 0, 0, E), narrow(ref, 0, 2 * E, E)}, 0);
      mine = concat({narrow(mine, 0, 0, E), narrow(mine, 0, 2 * E, E)}, 0);
    }
    const double e = rel_l2(mine, ref);
    const double tol = std::max(kNoiseMultiple * f.rel_l2_floor_of(key), kFloorEps);
    CHECK_MESSAGE(e <= tol, key << ": rel. L2 " << e << " > " << tol);
    worst_ratio = std::max(worst_ratio, e / std::max(f.rel_l2_floor_of(key), 1e-30));
    ++compared;
  }
  CHECK(compared == 277);  // 279 tensors, 2 frozen
  MESSAGE("worst parameter gradient: " << worst_ratio << " x its noise floor (rel. L2)");
  REQUIRE(r.images.grad().defined());
  const double e = rel_l2(r.images.grad(), f.io.get("grad/images_norm"));
  MESSAGE("grad/images_norm: rel. L2 " << e << " (noise floor " << f.rel_l2_floor_of("grad/images_norm") << ")");
  CHECK_MESSAGE(e <= kNoiseMultiple * f.rel_l2_floor_of("grad/images_norm"), "grad/images_norm: rel. L2 " << e);
}

TEST_CASE("parity/camera-token queries (the release's, behind a flag) cannot change the BEV output") {
  // The release appends the cameras' CLS tokens as extra queries and chains them through the
  // projectors (the fixture was made that way). With use_sa off each query is processed alone, so
  // with or without them the BEV tokens must agree - and with them still match the fixture.
  Fixture f;
  Run plain = run_forward(f, false);
  Fixture g;
  g.config.camera_token_queries = true;
  Run with = run_forward(g, false);
  for (int p = 0; p < 4; ++p) {
    CHECK(err_over_max(with.trace.bev_tokens[p], plain.trace.bev_tokens[p]) <= kFloorEps);
    check_against(g, with.trace.bev_tokens[p], "proj/bev" + std::to_string(p), {16, 64});
  }
  check_against(g, with.bev, "dpt/out", {16, 32, 32});
}

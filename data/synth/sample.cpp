#include "data/synth/sample.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <stdexcept>

#include "data/synth/render.h"

namespace vigt::synth {

const char* split_name(Split split) {
  switch (split) {
    case Split::train: return "train";
    case Split::val: return "val";
    case Split::heldout: return "heldout";
  }
  return "?";
}

RigFamily family_of(int64_t index) {
  static const RigFamily kCycle[4] = {RigFamily::nuscenes6, RigFamily::av2_7, RigFamily::wild, RigFamily::waymo5};
  return kCycle[index % 4];
}

Split split_of(int64_t index) {
  if (family_of(index) == kHeldOutFamily) return Split::heldout;
  return (index / 4) % 4 == 1 ? Split::val : Split::train;
}

uint64_t sample_seed(uint64_t dataset_seed, int64_t index) { return mix64(dataset_seed, uint64_t(index)); }

std::string scene_name(int64_t index) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "scene_%06lld", static_cast<long long>(index));
  return buf;
}

namespace {

// f32 [H, W] camera-frame depth (0 = sky) -> u8 [3, H, W]: SynthConfig::ImageContent::depth's encoding.
Tensor depth_as_image(const Tensor& depth) {
  const int64_t h = depth.size(0), w = depth.size(1);
  Tensor out = zeros({3, h, w}, DType::u8);
  const float* z = depth.data<float>();
  uint8_t* px = out.data<uint8_t>();
  for (int64_t i = 0; i < h * w; ++i) {
    if (z[i] <= 0) continue;
    const double near = std::min(1.0, 2.0 / z[i]), mid = std::exp(-z[i] / 20.0), far = std::exp(-z[i] / 60.0);
    px[i] = uint8_t(std::lround(255 * near));
    px[h * w + i] = uint8_t(std::lround(255 * mid));
    px[2 * h * w + i] = uint8_t(std::lround(255 * far));
  }
  return out;
}

}  // namespace

void SynthConfig::validate() const {
  if (image_short_side < 8 || image_short_side > 4096)
    throw std::invalid_argument("synth config: image_short_side " + std::to_string(image_short_side) + " is outside [8, 4096] px");
  if (ssaa < 1 || ssaa > 8) throw std::invalid_argument("synth config: ssaa " + std::to_string(ssaa) + " is outside [1, 8]");
  if (lidar_azimuth_steps < 0 || lidar_azimuth_steps > 1 << 16)
    throw std::invalid_argument("synth config: lidar_azimuth_steps " + std::to_string(lidar_azimuth_steps) + " is outside [0, 65536]");
}

std::array<double, 16> rigid_rows(const Rigid& r) {
  return {r.R.m[0][0], r.R.m[0][1], r.R.m[0][2], r.t.x, r.R.m[1][0], r.R.m[1][1], r.R.m[1][2], r.t.y,
          r.R.m[2][0], r.R.m[2][1], r.R.m[2][2], r.t.z, 0, 0, 0, 1};
}

SynthSample generate_sample(uint64_t dataset_seed, int64_t index, const SynthConfig& config,
                            const data::LoadOptions& load_options) {
  config.validate();
  if (index < 0) throw std::invalid_argument("generate_sample: negative sample index " + std::to_string(index));
  SynthSample s;
  s.dataset_seed = dataset_seed;
  s.index = index;
  s.seed = sample_seed(dataset_seed, index);
  s.name = scene_name(index);
  s.family = family_of(index);
  s.split = split_of(index);
  auto scene = std::make_shared<Scene>(generate_scene(s.seed));
  s.scene = scene;
  s.caster = std::make_shared<RayCaster>(*scene);
  s.rig = make_rig(s.family, s.seed, config.image_short_side, config.lidar_azimuth_steps);

  RenderOptions ro;
  ro.ssaa = config.ssaa;
  if (config.render_images)
    for (size_t c = 0; c < s.rig.cameras.size(); ++c)
      s.images.push_back(config.image_content == SynthConfig::ImageContent::depth
                             ? depth_as_image(render_depth(*s.caster, s.rig.cameras[c]))
                             : render_camera(*s.caster, s.rig.cameras[c], mix64(s.seed, 0xC000 + c), ro));
  for (size_t l = 0; l < s.rig.lidars.size(); ++l)
    s.sweeps.push_back(simulate_lidar(*s.caster, s.rig.lidars[l], mix64(s.seed, 0x1D00 + l)));
  const bool want_gt = config.ground_truth == SynthConfig::GroundTruth::always ||
                       (config.ground_truth == SynthConfig::GroundTruth::validation && s.split != Split::train);
  if (want_gt) s.gt = compute_occupancy(*s.caster, s.rig, s.sweeps);

  // --- the Frame load_frame() would return (data/frame.cpp), built from the same doubles that
  // calib.json stores (nlohmann writes doubles so they read back exactly).
  data::Frame& f = s.frame;
  f.dataset = std::string("vigt-synth/") + family_name(s.family);
  f.scene_name = s.name, f.scene_token = s.name, f.sample_token = s.name;
  f.timestamp_us = index * 500000;
  for (size_t c = 0; c < s.rig.cameras.size(); ++c) {
    const CameraModel& m = s.rig.cameras[c];
    data::CameraView v;
    v.channel = m.name;
    v.file = m.name + ".png";
    if (config.render_images) v.image = s.images[c];
    const double k[9] = {m.fx, 0, m.cx, 0, m.fy, m.cy, 0, 0, 1};
    v.intrinsics = from_buffer(k, {3, 3});
    const std::array<double, 16> rows = rigid_rows(m.cam_to_ego);
    v.cam_to_ego = from_buffer(rows.data(), {4, 4});
    v.ego_to_cam = data::rigid_inverse(v.cam_to_ego);
    v.width = m.width, v.height = m.height;
    v.timestamp_us = f.timestamp_us;
    v.is_front = m.is_front;
    if (m.is_front) f.front_camera_idx = int64_t(c);
    f.cameras.push_back(std::move(v));
  }
  std::vector<float> xyz, origins, intensity;
  std::vector<int32_t> ring;
  const double min_range2 = load_options.min_range * load_options.min_range;
  for (size_t l = 0; l < s.sweeps.size(); ++l) {
    const LidarSweep& sw = s.sweeps[l];
    const std::array<double, 16> m = rigid_rows(sw.model.lidar_to_ego);
    if (l == 0) f.lidar_to_ego = from_buffer(m.data(), {4, 4});
    const int64_t n = sw.size();
    f.counts.raw += n;
    const float* v = sw.points.data();
    for (int64_t i = 0; i < n; ++i) {
      // The same arithmetic, in the same order, as load_frame.
      const double x = v[5 * i], y = v[5 * i + 1], z = v[5 * i + 2];
      if (x * x + y * y + z * z < min_range2) { ++f.counts.near_range; continue; }
      const double ex = m[0] * x + m[1] * y + m[2] * z + m[3];
      const double ey = m[4] * x + m[5] * y + m[6] * z + m[7];
      const double ez = m[8] * x + m[9] * y + m[10] * z + m[11];
      if (load_options.drop_ego_box && load_options.ego_box.contains(ex, ey)) { ++f.counts.ego_box; continue; }
      xyz.insert(xyz.end(), {float(ex), float(ey), float(ez)});
      origins.insert(origins.end(), {float(m[3]), float(m[7]), float(m[11])});
      intensity.push_back(v[5 * i + 3]);
      ring.push_back(int32_t(v[5 * i + 4]));
    }
  }
  const int64_t kept = int64_t(intensity.size());
  f.counts.kept = kept;
  f.points = from_buffer(xyz.data(), {kept, 3});
  f.ray_origins = from_buffer(origins.data(), {kept, 3});
  f.intensity = from_buffer(intensity.data(), {kept});
  f.ring = from_buffer(ring.data(), {kept});
  return s;
}

}  // namespace vigt::synth

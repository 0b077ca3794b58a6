#include "data/synth/rig.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace vigt::synth {
namespace {

// Nominal camera: mount (metres, ego), yaw/pitch (deg, yaw left-positive, pitch up-positive),
// focal length and image size at the native resolution (pixels), principal point (native px).
struct CameraSpec {
  const char* name;
  Vec3 t;
  double yaw, pitch;
  double f;
  int w, h;
  double cx, cy;
};

// nuScenes (domain.md 5.4 table), listed in the demo order load_frame() uses for these names.
const CameraSpec kNuScenes[] = {
    {"CAM_FRONT_LEFT", {1.52, 0.49, 1.51}, 55.2, 0.1, 1273, 1600, 900, 810, 490},
    {"CAM_FRONT", {1.70, 0.02, 1.51}, 0.3, -0.3, 1266, 1600, 900, 816, 491},
    {"CAM_FRONT_RIGHT", {1.55, -0.49, 1.50}, -56.4, -0.8, 1261, 1600, 900, 818, 486},
    {"CAM_BACK_LEFT", {1.04, 0.48, 1.59}, 108.6, -0.9, 1257, 1600, 900, 797, 480},
    {"CAM_BACK", {0.03, 0.00, 1.58}, 179.9, 1.0, 809, 1600, 900, 829, 501},
    {"CAM_BACK_RIGHT", {1.01, -0.48, 1.56}, -110.8, -0.9, 1260, 1600, 900, 792, 490},
};
// Argoverse 2 ring (domain.md 5.4): landscape cameras fx/W ~ 0.82; the front one portrait with
// HFOV ~ 47 deg. Order: front, then around to the left.
const CameraSpec kAv2[] = {
    {"ring_front_center", {1.60, 0.00, 1.42}, 0.5, 0.0, 1780, 1550, 2048, 775, 1024},
    {"ring_front_left", {1.48, 0.20, 1.41}, 45, -3.0, 1680, 2048, 1550, 1024, 775},
    {"ring_side_left", {1.34, 0.27, 1.42}, 99, 0.0, 1680, 2048, 1550, 1024, 775},
    {"ring_rear_left", {1.09, 0.12, 1.43}, 153, 0.0, 1680, 2048, 1550, 1024, 775},
    {"ring_rear_right", {1.06, -0.12, 1.43}, -153, 0.0, 1680, 2048, 1550, 1024, 775},
    {"ring_side_right", {1.34, -0.27, 1.42}, -99, 0.0, 1680, 2048, 1550, 1024, 775},
    {"ring_front_right", {1.56, -0.19, 1.42}, -45, -3.0, 1680, 2048, 1550, 1024, 775},
};
// Waymo-like (approximate, domain.md flags it): HFOV ~ 50 deg (f = 960 / tan 25 deg at 1920
// wide), roof mount ~2.1 m, no rear coverage.
const CameraSpec kWaymo[] = {
    {"FRONT", {1.55, 0.00, 2.10}, 0, 0, 2059, 1920, 1280, 960, 640},
    {"FRONT_LEFT", {1.50, 0.10, 2.10}, 45, 0, 2059, 1920, 1280, 960, 640},
    {"SIDE_LEFT", {1.40, 0.15, 2.10}, 90, 0, 2059, 1920, 886, 960, 443},
    {"SIDE_RIGHT", {1.40, -0.15, 2.10}, -90, 0, 2059, 1920, 886, 960, 443},
    {"FRONT_RIGHT", {1.50, -0.10, 2.10}, -45, 0, 2059, 1920, 1280, 960, 640},
};

std::vector<double> linspace(double a, double b, int n) {
  std::vector<double> v(static_cast<size_t>(n));
  for (int i = 0; i < n; ++i) v[size_t(i)] = a + (b - a) * i / (n - 1);
  return v;
}

// OpenCV camera axes -> ego for a camera looking along ego +x: cam z -> ego x, cam x -> -y,
// cam y -> -z; then pitch (about ego y, up-positive), yaw (about ego z), roll about the axis.
Mat3 camera_rotation(double yaw, double pitch, double roll) {
  Mat3 base;
  base.m[0][0] = 0, base.m[0][1] = 0, base.m[0][2] = 1;
  base.m[1][0] = -1, base.m[1][1] = 0, base.m[1][2] = 0;
  base.m[2][0] = 0, base.m[2][1] = -1, base.m[2][2] = 0;
  return rot_z(yaw) * rot_y(-pitch) * rot_x(roll) * base;
}

}  // namespace

const char* family_name(RigFamily family) {
  switch (family) {
    case RigFamily::nuscenes6: return "nuscenes6";
    case RigFamily::av2_7: return "av2_7";
    case RigFamily::waymo5: return "waymo5";
    case RigFamily::wild: return "wild";
  }
  return "?";
}

RigFamily family_from_name(const std::string& name) {
  for (int i = 0; i < kNumFamilies; ++i)
    if (name == family_name(RigFamily(i))) return RigFamily(i);
  throw std::invalid_argument("unknown rig family \"" + name + "\" (expected nuscenes6, av2_7, waymo5 or wild)");
}

Rig make_rig(RigFamily family, uint64_t sample_seed, int short_side, int azimuth_steps) {
  if (short_side < 8) throw std::invalid_argument("make_rig: image short side " + std::to_string(short_side) + " px is below 8");
  if (azimuth_steps < 0) throw std::invalid_argument("make_rig: negative LiDAR azimuth steps");
  Rng rng(mix64(sample_seed, 0x816));
  Rig rig;
  rig.family = family;
  const bool wild = family == RigFamily::wild;
  rig.layout = wild ? (rng.bernoulli(0.5) ? RigFamily::nuscenes6 : RigFamily::av2_7) : family;

  const CameraSpec* specs = kNuScenes;
  size_t n = 6;
  if (rig.layout == RigFamily::av2_7) specs = kAv2, n = 7;
  if (rig.layout == RigFamily::waymo5) specs = kWaymo, n = 5;

  // Per-scene jitter (domain.md 5.4): yaw +-2 deg, pitch/roll +-1 deg, translation +-5 cm, focal
  // +-3 %, principal point +-2 %. Wild: yaw +-8 deg, focal +-15 %, whole-rig height +-0.3 m.
  const double yaw_j = wild ? 8 : 2, focal_j = wild ? 0.15 : 0.03;
  const double height_shift = wild ? rng.symmetric(0.3) : 0.0;
  for (size_t i = 0; i < n; ++i) {
    const CameraSpec& s = specs[i];
    CameraModel c;
    c.name = s.name;
    const double scale = double(short_side) / std::min(s.w, s.h);
    c.width = int(std::lround(s.w * scale)), c.height = int(std::lround(s.h * scale));
    const double sx = double(c.width) / s.w, sy = double(c.height) / s.h;
    const double focal = 1 + rng.symmetric(focal_j);
    c.fx = s.f * sx * focal, c.fy = s.f * sy * focal;
    c.cx = s.cx * sx + rng.symmetric(0.02) * c.width;
    c.cy = s.cy * sy + rng.symmetric(0.02) * c.height;
    const double yaw = deg2rad(s.yaw + rng.symmetric(yaw_j)), pitch = deg2rad(s.pitch + rng.symmetric(1));
    const double roll = deg2rad(rng.symmetric(1));
    c.cam_to_ego.R = camera_rotation(yaw, pitch, roll);
    c.cam_to_ego.t = {s.t.x + rng.symmetric(0.05), s.t.y + rng.symmetric(0.05), s.t.z + rng.symmetric(0.05) + height_shift};
    c.is_front = i == (rig.layout == RigFamily::nuscenes6 ? 1u : 0u);
    rig.cameras.push_back(c);
  }

  // LiDAR units. The nuScenes frame is yawed -90 deg (sensor +y forward, +x right); the others
  // use x forward, so both conventions reach the loader. Mount jitter +-2 cm, tilt +-0.3 deg.
  auto unit = [&](const char* name, Vec3 t, double yaw_deg, std::vector<double> el, int steps) {
    LidarModel l;
    l.name = name;
    l.lidar_to_ego.R = rot_z(deg2rad(yaw_deg + rng.symmetric(0.3))) * rot_y(deg2rad(rng.symmetric(0.3))) * rot_x(deg2rad(rng.symmetric(0.3)));
    l.lidar_to_ego.t = {t.x + rng.symmetric(0.02), t.y + rng.symmetric(0.02), t.z + rng.symmetric(0.02) + height_shift};
    l.elevations_deg = std::move(el);
    l.azimuth_steps = azimuth_steps > 0 ? azimuth_steps : steps;
    rig.lidars.push_back(l);
  };
  const bool beams64 = wild ? rng.bernoulli(0.5) : rig.layout == RigFamily::waymo5;
  if (rig.layout == RigFamily::av2_7 && !(wild && beams64)) {
    // Two stacked 32-beam units, each with its own origin; the lower one interleaves its rings.
    const double half = 40.0 / 31 / 2;
    unit("LIDAR_UP", {1.35, 0, 1.95}, 0, linspace(-25, 15, 32), 512);
    unit("LIDAR_DOWN", {1.35, 0, 1.80}, 0, linspace(-25 + half, 15 + half, 32), 512);
  } else if (beams64) {
    unit("LIDAR_TOP", {1.43, 0, 2.18}, 0, linspace(-24.9, 2.0, 64), 512);
  } else {
    unit("LIDAR_TOP", {0.9437, 0, 1.8402}, -90, linspace(-30.67, 10.67, 32), 1024);
  }
  return rig;
}

}  // namespace vigt::synth

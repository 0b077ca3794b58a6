// Mask b of domain.md 2.1 (AbsRel / Chamfer on the rays a camera sees) and the valid-ray rules
// (ROI, ego box, minimum range), on a hand-made frame whose visible subset is known (label
// `metrics`).
#include <doctest/doctest.h>

#include <array>
#include <cmath>
#include <vector>

#include "vigt/apps/evaluation.h"

using namespace vigt;

namespace {

// A pinhole camera at ego (0, 0, 1.5): fx = fy = 50, (cx, cy) = (50, 40), 100 x 80 px, so
// u = 50 + 50 x_c / z_c in [0, 100) spans x_c / z_c in [-1, 1), i.e. +-45 deg. rotation: the
// camera -> ego matrix (columns = the OpenCV camera axes x right, y down, z forward in the ego
// frame).
data::CameraView camera(const std::string& name, const std::array<double, 9>& rotation) {
  data::CameraView c;
  c.channel = name;
  const double K[9] = {50, 0, 50, 0, 50, 40, 0, 0, 1};
  c.intrinsics = from_buffer(K, {3, 3});
  const double t[3] = {0, 0, 1.5};
  double c2e[16] = {}, e2c[16] = {};
  for (int r = 0; r < 3; ++r) {
    for (int k = 0; k < 3; ++k) c2e[4 * r + k] = rotation[size_t(3 * r + k)], e2c[4 * r + k] = rotation[size_t(3 * k + r)];
    c2e[4 * r + 3] = t[r];
    e2c[4 * r + 3] = -(rotation[size_t(r)] * t[0] + rotation[size_t(3 + r)] * t[1] + rotation[size_t(6 + r)] * t[2]);
  }
  c2e[15] = e2c[15] = 1;
  c.cam_to_ego = from_buffer(c2e, {4, 4});
  c.ego_to_cam = from_buffer(e2c, {4, 4});
  c.width = 100, c.height = 80;
  return c;
}

// Looking along ego +x: camera x -> ego -y, y -> ego -z, z -> ego +x.
const std::array<double, 9> kFront = {0, 0, 1, -1, 0, 0, 0, -1, 0};
// Looking along ego -x: camera x -> ego +y, y -> ego -z, z -> ego -x.
const std::array<double, 9> kRear = {0, 0, -1, 1, 0, 0, 0, -1, 0};

// The returns, LiDAR at the camera centre. Projections into the front camera (u, v):
const std::vector<std::array<float, 3>> kPoints = {
    {10, 0, 1.5},      // 0: (50, 40)             visible
    {10, 5, 1.5},      // 1: (25, 40)             visible
    {10, -9.9f, 1.5},  // 2: (99.5, 40)           visible
    {10, -10, 1.5},    // 3: (100, 40)            u = width: outside
    {10, 10, 1.5},     // 4: (0, 40)              u = 0: inside
    {10, 0, -0.5},     // 5: (50, 50)             visible
    {4, 0, 5.2},       // 6: (50, -6.25)          above the image
    {-10, 0, 1.5},     // 7: behind the camera (the rear camera's centre pixel)
    {-10, 3, 0},       // 8: behind (rear camera: (65, 47.5))
    {2, 0.5f, 0.2f},   // 9: (37.5, 72.5) visible, but inside the ego box: never scored
};

data::Frame frame(bool with_rear) {
  data::Frame f;
  f.cameras.push_back(camera("CAM_FRONT", kFront));
  if (with_rear) f.cameras.push_back(camera("CAM_BACK", kRear));
  f.front_camera_idx = 0;
  std::vector<float> p, o;
  for (const auto& q : kPoints) p.insert(p.end(), q.begin(), q.end()), o.insert(o.end(), {0.0f, 0.0f, 1.5f});
  const int64_t n = int64_t(kPoints.size());
  f.points = from_buffer(p.data(), {n, 3});
  f.ray_origins = from_buffer(o.data(), {n, 3});
  return f;
}

}  // namespace

TEST_CASE("metrics/visibility: camera_visible on a hand-made frame") {
  const data::Frame f = frame(false);
  const std::vector<uint8_t> vis = apps::camera_visible(f, f.points.data<float>(), f.points.size(0));
  CHECK(vis == std::vector<uint8_t>{1, 1, 1, 0, 1, 1, 0, 0, 0, 1});
  // "At least one camera": the rear camera adds the two points behind.
  const data::Frame g = frame(true);
  CHECK(apps::camera_visible(g, g.points.data<float>(), g.points.size(0)) == std::vector<uint8_t>{1, 1, 1, 0, 1, 1, 0, 1, 1, 1});
}

TEST_CASE("metrics/visibility: valid rays and the camera-visible AbsRel / Chamfer of a wall") {
  const data::Frame f = frame(false);
  apps::EvalOptions opt;
  // ROI, range >= 1 m and the ego box: every point but 9 (inside the box, range 2.4 m) is scored.
  CHECK(apps::select_rays(f, opt) == std::vector<int64_t>{0, 1, 2, 3, 4, 5, 6, 7, 8});
  apps::EvalOptions no_box = opt;
  no_box.rays.ego_box.enabled = false;
  CHECK(apps::select_rays(f, no_box).size() == 10);
  // The field: a wall, occupied for x >= 10. Rays 0-5 end on it: depth within one 0.05 m step of
  // the range (>= 10 m), relative error <= 0.005. Rays 6-8 meet nothing inside the ROI: depth 0,
  // relative error 1. So AbsRel over the 9 rays is (3 + at most 6 x 0.005) / 9, over the 5
  // camera-visible rays (0, 1, 2, 4, 5) at most 0.005; Chamfer on the visible rays: each rendered
  // point lies within a step of its own GT point, both directions <= 0.05 m.
  const eval::LogitField wall = [](const float* p, int64_t n, float* l) {
    for (int64_t i = 0; i < n; ++i) l[i] = p[3 * i] >= 10.0f ? 30.0f : -30.0f;
  };
  opt.voxels_enabled = false;
  const apps::FrameMetrics m = apps::evaluate_frame(wall, f, {"hand", "test", "val"}, nullptr, opt);
  CHECK(m.rays == 9);
  CHECK(m.visible_rays == 5);
  CHECK(m.absrel >= 3.0 / 9.0);
  CHECK(m.absrel <= (3.0 + 6 * 0.005) / 9.0);
  CHECK(m.absrel_visible <= 0.005);
  CHECK(m.chamfer_visible.chamfer <= 0.05);
  CHECK(m.chamfer.chamfer > 1.0);  // the three rays rendered at their origins are metres off
  // The aggregate and the JSON carry the visible subset per family and overall.
  apps::EvalReport rep;
  rep.add(m);
  CHECK(rep.overall.absrel_visible.mean() == m.absrel_visible);
  CHECK(rep.overall.visible_fraction.mean() == doctest::Approx(5.0 / 9.0));
  const std::string js = apps::report_json(rep, false);
  CHECK(js.find("\"absrel_visible\"") != std::string::npos);
  CHECK(js.find("\"chamfer_visible\"") != std::string::npos);
  // A camera without calibration is bad input, named.
  data::Frame bad = frame(false);
  bad.cameras[0].intrinsics = Tensor();
  CHECK_THROWS_WITH_AS(apps::camera_visible(bad, bad.points.data<float>(), 1), doctest::Contains("CAM_FRONT"), std::invalid_argument);
}

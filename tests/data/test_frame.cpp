// The real nuScenes frame (shared/data/nuscenes-sample): counts after the filters, camera order,
// calibration, and that the points land where the README says they do.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>

#include "data/frame.h"
#include "tests/shared_path.h"

using namespace vigt;
using namespace vigt::data;

namespace {

std::filesystem::path sample_dir() { return vigt::test::shared_path("data/nuscenes-sample"); }

nlohmann::json sample_calib() {
  std::ifstream f(sample_dir() / "calib.json");
  REQUIRE(f.good());
  return nlohmann::json::parse(f);
}

std::vector<double> flat(const nlohmann::json& m) {
  std::vector<double> v;
  for (const auto& row : m)
    for (const auto& x : row) v.push_back(x.get<double>());
  return v;
}

// Frame with images skipped: the LiDAR and calibration tests need no JPEG decode.
const Frame& sample_frame_no_images() {
  static const Frame frame = [] {
    LoadOptions o;
    o.load_images = false;
    return load_frame(sample_dir(), o);
  }();
  return frame;
}

}  // namespace

TEST_CASE("data/frame/real_counts_match_readme") {
  const Frame& f = sample_frame_no_images();
  // README: 34688 points; 8526 have 3D range < 2.5 m (roof and body); 26162 remain.
  CHECK(f.counts.raw == 34688);
  CHECK(f.counts.near_range == 8526);
  CHECK(f.counts.raw - f.counts.near_range == 26162);
  CHECK(f.counts.kept == f.counts.raw - f.counts.near_range - f.counts.ego_box);
  MESSAGE("ego box x in (-1, 3.5), |y| < 1 drops " << f.counts.ego_box << " more; kept " << f.counts.kept);
  CHECK(f.points.shape() == Shape{f.counts.kept, 3});
  CHECK(f.ray_origins.shape() == Shape{f.counts.kept, 3});
  CHECK(f.intensity.shape() == Shape{f.counts.kept});
  CHECK(f.ring.shape() == Shape{f.counts.kept});
  // With the filters off every point comes back.
  LoadOptions all;
  all.load_images = false;
  all.min_range = 0;
  all.drop_ego_box = false;
  CHECK(load_frame(sample_dir(), all).counts.kept == 34688);
}

TEST_CASE("data/frame/real_points_in_ego_frame") {
  const Frame& f = sample_frame_no_images();
  const auto calib = sample_calib();
  const auto t = flat(calib["lidar"]["T_lidar_to_ego"]);
  const float* p = f.points.data<float>();
  const float* o = f.ray_origins.data<float>();
  const float* in = f.intensity.data<float>();
  const int32_t* ring = f.ring.data<int32_t>();
  std::map<int64_t, int64_t> z_hist;  // 5 cm bins of ego z
  int64_t origin_mismatch = 0, too_near = 0, in_box = 0, bad_attr = 0;
  for (int64_t i = 0; i < f.counts.kept; ++i) {
    origin_mismatch += o[3 * i] != float(t[3]) || o[3 * i + 1] != float(t[7]) || o[3 * i + 2] != float(t[11]);
    const double dx = p[3 * i] - o[3 * i], dy = p[3 * i + 1] - o[3 * i + 1], dz = p[3 * i + 2] - o[3 * i + 2];
    // Range is kept by the rigid transform; float32 storage of coordinates up to ~100 m moves it by < 1e-4.
    too_near += std::sqrt(dx * dx + dy * dy + dz * dz) < 2.5 - 1e-4;
    in_box += p[3 * i] > -1.0 && p[3 * i] < 3.5 && std::abs(p[3 * i + 1]) < 1.0;
    bad_attr += !(in[i] >= 0 && in[i] <= 255) || ring[i] < 0 || ring[i] > 31;
    z_hist[int64_t(std::floor(p[3 * i + 2] / 0.05))]++;
  }
  CHECK(origin_mismatch == 0);
  CHECK(too_near == 0);
  CHECK(in_box == 0);
  CHECK(bad_attr == 0);
  // README: road points sit at ego z ~ 0.00 m (histogram mode); in the lidar frame they are at
  // z ~ -1.84, so a missing or wrong transform puts the mode far away.
  auto mode = std::max_element(z_hist.begin(), z_hist.end(), [](auto& a, auto& b) { return a.second < b.second; });
  const double mode_z = (double(mode->first) + 0.5) * 0.05;
  MESSAGE("ego z histogram mode " << mode_z << " m (" << mode->second << " points)");
  CHECK(std::abs(mode_z) <= 0.1);
}

TEST_CASE("data/frame/real_cameras_order_and_calibration") {
  const Frame f = load_frame(sample_dir());
  const auto calib = sample_calib();
  REQUIRE(f.cameras.size() == 6);
  for (size_t i = 0; i < 6; ++i) {
    const CameraView& cam = f.cameras[i];
    CHECK(cam.channel == demo_camera_order()[i]);
    CHECK(cam.is_front == (i == 1));
    CHECK(cam.image.shape() == Shape{3, 900, 1600});
    CHECK(cam.image.dtype() == DType::u8);
    CHECK(cam.width == 1600);
    CHECK(cam.height == 900);
    const auto& cj = calib["cameras"][cam.channel];
    CHECK(to_vector(cam.intrinsics) == flat(cj["K"]));
    CHECK(to_vector(cam.cam_to_ego) == flat(cj["T_cam_to_ego"]));
    CHECK(cam.timestamp_us == cj["timestamp_us"].get<int64_t>());
    CHECK(cam.file.filename() == cj["file"].get<std::string>());
  }
  CHECK(f.front_camera_idx == 1);
  CHECK(f.sample_token == calib["sample_token"].get<std::string>());
  CHECK(f.scene_name == "scene-0061");
  CHECK(f.timestamp_us == calib["timestamp_us"].get<int64_t>());
  CHECK(f.ego_to_global.defined());
  // The image is not blank: the decode produced a real picture (std of one channel well above 0).
  const auto px = to_vector(f.cameras[1].image);
  double mean = 0, var = 0;
  for (double v : px) mean += v;
  mean /= double(px.size());
  for (double v : px) var += (v - mean) * (v - mean);
  CHECK(std::sqrt(var / double(px.size())) > 20.0);
}

TEST_CASE("data/frame/real_projection_matches_readme") {
  const Frame& f = sample_frame_no_images();
  // ego_to_cam is motion-compensated: README says the camera positions differ from the static
  // chain by up to 0.40 m (CAM_FRONT_LEFT, 43 ms at 9.3 m/s) and the rotation by < 0.07 deg.
  const CameraView& fl = f.cameras[size_t(f.camera_index("CAM_FRONT_LEFT"))];
  const auto comp = to_vector(rigid_inverse(fl.ego_to_cam)), stat = to_vector(fl.cam_to_ego);
  const double gap = std::hypot(comp[3] - stat[3], comp[7] - stat[7], comp[11] - stat[11]);
  MESSAGE("CAM_FRONT_LEFT motion-compensation gap " << gap << " m");
  CHECK(gap > 0.35);
  CHECK(gap < 0.45);
  // README verification: 20206 of the 26162 points project into at least one camera, 3067..4826
  // per camera (devkit projection, no half-pixel offset).
  std::vector<char> seen(size_t(f.counts.kept), 0);
  const float* p = f.points.data<float>();
  for (const CameraView& cam : f.cameras) {
    const auto m = to_vector(cam.ego_to_cam), k = to_vector(cam.intrinsics);
    int64_t in_image = 0;
    for (int64_t i = 0; i < f.counts.kept; ++i) {
      const double x = p[3 * i], y = p[3 * i + 1], z = p[3 * i + 2];
      const double cx = m[0] * x + m[1] * y + m[2] * z + m[3];
      const double cy = m[4] * x + m[5] * y + m[6] * z + m[7];
      const double cz = m[8] * x + m[9] * y + m[10] * z + m[11];
      if (cz <= 0) continue;
      const double u = (k[0] * cx + k[1] * cy + k[2] * cz) / cz, v = (k[4] * cy + k[5] * cz) / cz;
      if (u >= 0 && u < double(cam.width) && v >= 0 && v < double(cam.height)) {
        ++in_image;
        seen[size_t(i)] = 1;
      }
    }
    MESSAGE(cam.channel << ": " << in_image << " points in the image");
    CHECK(in_image >= 3067);
    CHECK(in_image <= 4826);
  }
  int64_t any = 0;
  for (char s : seen) any += s;
  MESSAGE(any << " points project into at least one camera");
  CHECK(any == 20206);
}

TEST_CASE("data/frame/rig_slots_go_counter_clockwise_from_the_front") {
  const Frame& f = sample_frame_no_images();
  const std::vector<int64_t> slots = rig_slots(f);
  REQUIRE(slots.size() == f.cameras.size());
  // Headings of the real rig (calib.json): FRONT 0, FRONT_LEFT +55, BACK_LEFT +110, BACK 180,
  // BACK_RIGHT -110, FRONT_RIGHT -55, so going left from the front gives this order.
  const std::vector<std::string> expected = {"CAM_FRONT", "CAM_FRONT_LEFT", "CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT", "CAM_FRONT_RIGHT"};
  for (size_t k = 0; k < expected.size(); ++k) {
    const int64_t c = f.camera_index(expected[k]);
    REQUIRE(c >= 0);
    CHECK_MESSAGE(slots[size_t(c)] == int64_t(k), expected[k]);
  }
  // A listing order is not a rig order: reversing the cameras gives the same slot per camera.
  Frame reversed = f;
  std::reverse(reversed.cameras.begin(), reversed.cameras.end());
  reversed.front_camera_idx = int64_t(f.cameras.size()) - 1 - f.front_camera_idx;
  const std::vector<int64_t> rs = rig_slots(reversed);
  for (size_t c = 0; c < f.cameras.size(); ++c) CHECK(rs[f.cameras.size() - 1 - c] == slots[c]);
}

// Bad input: each defect written into a small synthetic frame in a temp dir must give a DataError
// that names the offending file and the problem. A well-formed copy of the same frame loads (the
// first test), so each failure below is caused by its one defect.
#include <doctest/doctest.h>
#include <stb/stb_image_write.h>
#include <unistd.h>

#include <cmath>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>

#include "data/data_error.h"
#include "data/frame.h"

using namespace vigt;
using namespace vigt::data;
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

json identity4() { return json::array({{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}, {0, 0, 0, 1}}); }

// A two-camera frame: 8x6 PNGs, a 4-point sweep (all beyond 2.5 m, outside the ego box), lidar at
// ego (1, 0, 2) with axes aligned. Tests edit calib / points / files, then write() and load.
struct TempFrame {
  fs::path dir;
  json calib;
  std::vector<float> points;  // x, y, z, intensity, ring per point
  TempFrame() {
    static int counter = 0;
    dir = fs::temp_directory_path() / ("vigt_data_test_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    fs::remove_all(dir);
    fs::create_directories(dir);
    json lidar = {{"file", "sweep.pcd.bin"}, {"T_lidar_to_ego", identity4()}};
    lidar["T_lidar_to_ego"][0][3] = 1.0;
    lidar["T_lidar_to_ego"][2][3] = 2.0;
    // Camera looking along ego +x: optical z = ego x, image x = -ego y, image y = -ego z.
    const json look_forward = json::array({{0, 0, 1, 1.5}, {-1, 0, 0, 0}, {0, -1, 0, 1.5}, {0, 0, 0, 1}});
    const json look_back = json::array({{0, 0, -1, -0.5}, {1, 0, 0, 0}, {0, -1, 0, 1.5}, {0, 0, 0, 1}});
    const json k = json::array({{10.0, 0, 4.0}, {0, 10.0, 3.0}, {0, 0, 1}});
    calib = {{"format", "vigt-nuscenes-frame-calib/1"},
             {"sample_token", "tok"},
             {"timestamp_us", 42},
             {"lidar", lidar},
             {"cameras",
              {{"CAM_BACK", {{"file", "back.png"}, {"K", k}, {"T_cam_to_ego", look_back}, {"width", 8}, {"height", 6}}},
               {"CAM_FRONT", {{"file", "front.png"}, {"K", k}, {"T_cam_to_ego", look_forward}, {"width", 8}, {"height", 6}}}}}};
    points = {10, 0, -1.5, 7, 3,  0, 8, 0, 100, 12,  -5, -5, 1, 255, 31,  20, 1, -2, 0, 0};
    for (const char* name : {"back.png", "front.png"}) {
      std::vector<uint8_t> rgb(8 * 6 * 3);
      for (size_t i = 0; i < rgb.size(); ++i) rgb[i] = uint8_t(i * 7);
      REQUIRE(stbi_write_png((dir / name).c_str(), 8, 6, 3, rgb.data(), 8 * 3) != 0);
    }
  }
  ~TempFrame() {
    std::error_code ec;
    fs::remove_all(dir, ec);
  }
  void write_bytes(const std::string& name, const std::string& bytes) const {
    std::ofstream f(dir / name, std::ios::binary);
    f.write(bytes.data(), std::streamsize(bytes.size()));
  }
  Frame load(const LoadOptions& options = {}) const {
    write_bytes("calib.json", calib.dump(1));
    write_bytes("sweep.pcd.bin", std::string(reinterpret_cast<const char*>(points.data()), points.size() * sizeof(float)));
    return load_frame(dir, options);
  }
};

// The DataError message of loading `frame`, or "" when it loaded (or threw something else, which
// the caller's checks then reject).
std::string load_error(const TempFrame& frame, const LoadOptions& options = {}) {
  try {
    frame.load(options);
  } catch (const DataError& e) {
    return e.what();
  }
  return "";
}

bool contains(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }

}  // namespace

TEST_CASE("data/frame_errors/valid_small_frame_loads") {
  TempFrame t;
  const Frame f = t.load();
  REQUIRE(f.cameras.size() == 2);
  CHECK(f.cameras[0].channel == "CAM_FRONT");  // demo order: FRONT before BACK
  CHECK(f.front_camera_idx == 0);
  CHECK(f.cameras[1].image.shape() == Shape{3, 6, 8});
  CHECK(f.counts.kept == 4);
  // Lidar at ego (1, 0, 2), axes aligned: point (10, 0, -1.5) -> ego (11, 0, 0.5).
  CHECK(f.points.value_at({0, 0}) == doctest::Approx(11.0));
  CHECK(f.points.value_at({0, 2}) == doctest::Approx(0.5));
  CHECK(f.ray_origins.value_at({3, 0}) == 1.0);
  CHECK(f.ray_origins.value_at({3, 2}) == 2.0);
  CHECK(f.intensity.value_at({1}) == 100.0);
  CHECK(f.ring.value_at({3}) == 0.0);
}

TEST_CASE("data/frame_errors/missing_camera_image") {
  TempFrame t;
  fs::remove(t.dir / "back.png");
  const std::string e = load_error(t);
  CHECK(contains(e, "back.png"));
  CHECK(contains(e, "does not exist"));
}

TEST_CASE("data/frame_errors/corrupt_jpeg") {
  for (const JpegDecoder decoder : {JpegDecoder::stb, JpegDecoder::libjpeg_turbo}) {
  CAPTURE(int(decoder));
  LoadOptions o;
  o.jpeg_decoder = decoder;
  TempFrame t;
  t.calib["cameras"]["CAM_FRONT"]["file"] = "front.jpg";
  // A JPEG start-of-image marker and then garbage; and separately a truncated real JPEG.
  t.write_bytes("front.jpg", std::string("\xFF\xD8\xFF\xE0\x00\x10JFIF\x00", 11) + std::string(200, '\x5a'));
  std::string e = load_error(t, o);
  CHECK(contains(e, "front.jpg"));
  CHECK(contains(e, "cannot decode image"));
  std::vector<uint8_t> rgb(8 * 6 * 3, 128);
  REQUIRE(stbi_write_jpg((t.dir / "front.jpg").c_str(), 8, 6, 3, rgb.data(), 90) != 0);
  CHECK(t.load(o).cameras.size() == 2);  // the intact JPEG loads
  std::ifstream in(t.dir / "front.jpg", std::ios::binary);
  const std::string whole((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  in.close();
  for (const size_t keep : {size_t(40), whole.size() - 20}) {  // cut in the header, then in the scan
    t.write_bytes("front.jpg", whole.substr(0, keep));
    e = load_error(t, o);
    CAPTURE(keep);
    CHECK(contains(e, "front.jpg"));
    CHECK(contains(e, "cannot decode image"));
  }
  t.write_bytes("front.jpg", "");
  CHECK(contains(load_error(t, o), "empty"));
  }
}

TEST_CASE("data/frame_errors/image_size_disagrees_with_calib") {
  TempFrame t;
  t.calib["cameras"]["CAM_BACK"]["width"] = 16;
  const std::string e = load_error(t);
  CHECK(contains(e, "back.png"));
  CHECK(contains(e, "8x6"));
}

TEST_CASE("data/frame_errors/sweep_size_not_multiple_of_20") {
  TempFrame t;
  t.points.push_back(1.0f);  // 21 floats = 84 bytes
  const std::string e = load_error(t);
  CHECK(contains(e, "sweep.pcd.bin"));
  CHECK(contains(e, "not a multiple of 20"));
}

TEST_CASE("data/frame_errors/non_finite_points") {
  for (const float bad : {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(),
                          -std::numeric_limits<float>::infinity()}) {
    TempFrame t;
    t.points[5 * 2 + 1] = bad;  // point 2, y
    const std::string e = load_error(t);
    CHECK(contains(e, "sweep.pcd.bin"));
    CHECK(contains(e, "point 2 has a non-finite y"));
  }
  TempFrame t;
  t.points[5 * 3 + 3] = std::numeric_limits<float>::quiet_NaN();  // point 3, intensity
  CHECK(contains(load_error(t), "point 3 has a non-finite intensity"));
  TempFrame r;
  r.points[5 * 1 + 4] = -3.0f;  // point 1, ring
  CHECK(contains(load_error(r), "point 1 has ring index"));
}

TEST_CASE("data/frame_errors/empty_sweep") {
  TempFrame t;
  t.points.clear();
  std::string e = load_error(t);
  CHECK(contains(e, "sweep.pcd.bin"));
  CHECK(contains(e, "empty"));
  // Points that are all filtered away (here: all within 2.5 m of the sensor) leave nothing to train on.
  TempFrame near;
  near.points = {1, 0, 0, 0, 0,  0, 1, 0, 0, 0};
  e = load_error(near);
  CHECK(contains(e, "sweep.pcd.bin"));
  CHECK(contains(e, "no LiDAR point is left"));
}

TEST_CASE("data/frame_errors/calib_missing_field") {
  struct Case { std::vector<std::string> path; std::string expect; };
  const std::vector<Case> cases = {
      {{"cameras", "CAM_FRONT", "K"}, "missing field \"cameras.CAM_FRONT.K\""},
      {{"cameras", "CAM_BACK", "T_cam_to_ego"}, "missing field \"cameras.CAM_BACK.T_cam_to_ego\""},
      {{"cameras", "CAM_BACK", "file"}, "missing field \"cameras.CAM_BACK.file\""},
      {{"lidar", "T_lidar_to_ego"}, "missing field \"lidar.T_lidar_to_ego\""},
      {{"lidar", "file"}, "missing field \"lidar.file\""},
      {{"lidar"}, "missing field \"calib.lidar\""},
      {{"cameras"}, "missing field \"calib.cameras\""},
      {{"format"}, "missing field \"calib.format\""},
  };
  for (const Case& c : cases) {
    TempFrame t;
    json* parent = &t.calib;
    for (size_t i = 0; i + 1 < c.path.size(); ++i) parent = &(*parent)[c.path[i]];
    REQUIRE(parent->erase(c.path.back()) == 1);
    const std::string e = load_error(t);
    CAPTURE(e);
    CHECK(contains(e, "calib.json"));
    CHECK(contains(e, c.expect));
  }
  TempFrame t;
  t.write_bytes("calib.json", "{ not json");
  try {
    load_frame(t.dir);
    FAIL("invalid JSON loaded");
  } catch (const DataError& e) {
    CHECK(contains(e.what(), "calib.json"));
    CHECK(contains(e.what(), "not valid JSON"));
  }
}

TEST_CASE("data/frame_errors/calib_bad_matrices") {
  {  // scaled rotation: not orthonormal
    TempFrame t;
    for (int i = 0; i < 3; ++i) t.calib["lidar"]["T_lidar_to_ego"][i][i] = 1.1;
    const std::string e = load_error(t);
    CHECK(contains(e, "calib.json"));
    CHECK(contains(e, "\"lidar.T_lidar_to_ego\" is not a rigid transform"));
    CHECK(contains(e, "not orthonormal"));
  }
  {  // shear in a camera mounting
    TempFrame t;
    t.calib["cameras"]["CAM_FRONT"]["T_cam_to_ego"][0][0] = 0.2;
    CHECK(contains(load_error(t), "\"cameras.CAM_FRONT.T_cam_to_ego\" is not a rigid transform"));
  }
  {  // a mirror is orthonormal but not a rotation
    TempFrame t;
    t.calib["lidar"]["T_lidar_to_ego"][1][1] = -1.0;
    CHECK(contains(load_error(t), "reflection"));
  }
  {  // projective bottom row
    TempFrame t;
    t.calib["lidar"]["T_lidar_to_ego"][3][0] = 0.5;
    CHECK(contains(load_error(t), "bottom row"));
  }
  {  // wrong shape
    TempFrame t;
    t.calib["cameras"]["CAM_BACK"]["K"] = json::array({{1, 0, 0}, {0, 1, 0}});
    CHECK(contains(load_error(t), "\"cameras.CAM_BACK.K\" is not a 3x3 matrix"));
  }
  {  // a string where a number belongs
    TempFrame t;
    t.calib["lidar"]["T_lidar_to_ego"][0][1] = "x";
    CHECK(contains(load_error(t), "non-number at [0][1]"));
  }
  {  // intrinsics with a zero focal length
    TempFrame t;
    t.calib["cameras"]["CAM_BACK"]["K"][0][0] = 0.0;
    CHECK(contains(load_error(t), "positive focal lengths"));
  }
  {  // point count disagreeing with calib
    TempFrame t;
    t.calib["lidar"]["num_points"] = 5;
    CHECK(contains(load_error(t), "num_points = 5"));
  }
}

TEST_CASE("data/frame/generic_rig_front_and_lidars") {
  // Non-nuScenes channel names: calib "camera_order" kept (nlohmann::json here sorts keys, so
  // without it the file order would be "ahead", "rear"), the front camera found by its optical
  // axis (CAM_FRONT renamed), or by an explicit "is_front"; two LiDARs keep their own ray origins.
  TempFrame t;
  json cams = t.calib["cameras"];
  t.calib["cameras"] = {{"rear", cams["CAM_BACK"]}, {"ahead", cams["CAM_FRONT"]}};
  t.calib["camera_order"] = {"rear", "ahead"};
  t.calib["cameras"]["rear"]["file"] = "back.png";
  json second = t.calib["lidar"];
  second["T_lidar_to_ego"][0][3] = -1.0;
  second["file"] = "sweep2.pcd.bin";
  t.calib["lidars"] = json::array({t.calib["lidar"], second});
  t.calib.erase("lidar");
  const float two[10] = {0, 0, 10, 1, 1,  30, 0, 0, 2, 2};
  t.write_bytes("sweep2.pcd.bin", std::string(reinterpret_cast<const char*>(two), sizeof two));
  Frame f = t.load();
  REQUIRE(f.cameras.size() == 2);
  CHECK(f.cameras[0].channel == "rear");
  CHECK(f.front_camera_idx == 1);
  CHECK(f.cameras[1].is_front);
  CHECK(!f.cameras[0].is_front);
  REQUIRE(f.counts.kept == 6);
  CHECK(f.ray_origins.value_at({0, 0}) == 1.0);
  CHECK(f.ray_origins.value_at({5, 0}) == -1.0);
  CHECK(f.points.value_at({5, 0}) == doctest::Approx(29.0));
  t.calib["cameras"]["rear"]["is_front"] = true;
  f = t.load();
  CHECK(f.front_camera_idx == 0);
  t.calib["cameras"]["ahead"]["is_front"] = true;
  CHECK(contains(load_error(t), "more than one camera"));
}

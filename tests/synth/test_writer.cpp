// Writing to disk: the .npz format, load_frame() on a written scene (equal to the in-memory
// streaming frame), byte-identical datasets at any thread count, the CLI and its preview PNG.
#include <doctest/doctest.h>

#include <cstdlib>
#include <cstring>
#include <nlohmann/json.hpp>
#include <set>
#include <thread>

#include <omp.h>

#include "data/data_error.h"
#include "data/frame.h"
#include "data/image_io.h"
#include "data/synth/npz.h"
#include "data/synth/writer.h"
#include "synth_test_util.h"

using namespace vigt;
using namespace vigt::synth;
using vigt::test::TempDir;

namespace {

bool same_bytes(const Tensor& a, const Tensor& b) {
  if (a.shape() != b.shape() || a.dtype() != b.dtype()) return false;
  const Tensor ca = contiguous_copy(a), cb = contiguous_copy(b);
  return std::memcmp(ca.raw_data(), cb.raw_data(), size_t(ca.numel()) * ca.element_size()) == 0;
}

uint32_t le32(const std::vector<uint8_t>& b, size_t at) {
  return uint32_t(b[at]) | uint32_t(b[at + 1]) << 8 | uint32_t(b[at + 2]) << 16 | uint32_t(b[at + 3]) << 24;
}

}  // namespace

TEST_CASE("synth/npz/format_and_roundtrip") {
  // Known CRC-32 answer ("123456789" -> 0xCBF43926, the standard check value).
  const char* check = "123456789";
  CHECK(crc32(reinterpret_cast<const uint8_t*>(check), 9) == 0xCBF43926u);
  std::vector<uint8_t> sem(200 * 200 * 16);
  for (size_t i = 0; i < sem.size(); ++i) sem[i] = uint8_t(i * 7 % 18);
  NpyArray h{"ground_height", "<f4", {3}, {}};
  const float hv[3] = {0.5f, -1.25f, 2.0f};
  h.data.assign(reinterpret_cast<const uint8_t*>(hv), reinterpret_cast<const uint8_t*>(hv) + 12);
  const std::vector<uint8_t> bytes = npz_bytes({{"semantics", "|u1", {200, 200, 16}, sem}, h});
  // Zip structure, read by hand: local header signature, stored (method 0), the entry name.
  CHECK(le32(bytes, 0) == 0x04034b50u);
  CHECK((bytes[8] | bytes[9] << 8) == 0);
  const uint32_t name_len = bytes[26] | bytes[27] << 8;
  CHECK(std::string(bytes.begin() + 30, bytes.begin() + 30 + name_len) == "semantics.npy");
  // The .npy inside: magic, version 1.0, header padded so the data starts at a multiple of 64.
  const size_t npy = 30 + name_len;
  CHECK(bytes[npy] == 0x93);
  CHECK(std::string(bytes.begin() + long(npy) + 1, bytes.begin() + long(npy) + 6) == "NUMPY");
  const size_t hlen = bytes[npy + 8] | bytes[npy + 9] << 8;
  CHECK((10 + hlen) % 64 == 0);
  const std::string header(bytes.begin() + long(npy) + 10, bytes.begin() + long(npy + 10 + hlen));
  CHECK(header.find("'descr': '|u1'") != std::string::npos);
  CHECK(header.find("'shape': (200, 200, 16)") != std::string::npos);
  CHECK(header.back() == '\n');
  // End of central directory record: 2 entries.
  const size_t eocd = bytes.size() - 22;
  CHECK(le32(bytes, eocd) == 0x06054b50u);
  CHECK((bytes[eocd + 10] | bytes[eocd + 11] << 8) == 2);

  const std::vector<NpyArray> back = parse_npz(bytes, "test.npz");
  REQUIRE(back.size() == 2);
  CHECK(back[0].name == "semantics");
  CHECK(back[0].descr == "|u1");
  CHECK(back[0].shape == std::vector<int64_t>{200, 200, 16});
  CHECK(back[0].data == sem);
  CHECK(back[1].shape == std::vector<int64_t>{3});
  CHECK(std::memcmp(back[1].data.data(), hv, 12) == 0);
  // A flipped data byte fails the CRC; a truncated archive is reported.
  std::vector<uint8_t> bad = bytes;
  bad[npy + 10 + hlen + 1000] ^= 1;
  CHECK_THROWS_WITH_AS(parse_npz(bad, "bad.npz"), doctest::Contains("CRC-32"), data::DataError);
  bad.assign(bytes.begin(), bytes.begin() + 5000);
  CHECK_THROWS_WITH_AS(parse_npz(bad, "short.npz"), doctest::Contains("short.npz"), data::DataError);
  CHECK_THROWS_AS(npz_bytes({{"x", "|u1", {4}, {1, 2, 3}}}), std::invalid_argument);
}

TEST_CASE("synth/writer/load_frame_reads_a_written_scene") {
  // Scene 5 of seed 3 is av2_7 / val: seven cameras (one portrait), two LiDARs, ground truth.
  const SynthSample s = generate_sample(3, 5);
  REQUIRE(s.family == RigFamily::av2_7);
  REQUIRE(s.split == Split::val);
  TempDir dir("load");
  write_sample(s, dir.path());
  const data::Frame f = data::load_frame(dir.path());
  CHECK(f.dataset == "vigt-synth/av2_7");
  CHECK(f.scene_token == "scene_000005");
  REQUIRE(f.cameras.size() == 7);
  CHECK(f.front_camera_idx == s.frame.front_camera_idx);
  CHECK(f.cameras[size_t(f.front_camera_idx)].channel == "ring_front_center");
  for (size_t c = 0; c < f.cameras.size(); ++c) {
    const data::CameraView &a = f.cameras[c], &b = s.frame.cameras[c];
    CAPTURE(a.channel);
    CHECK(a.channel == b.channel);
    CHECK(same_bytes(a.image, b.image));  // PNG is lossless: the streamed image is the stored one
    CHECK(same_bytes(a.intrinsics, b.intrinsics));
    CHECK(same_bytes(a.cam_to_ego, b.cam_to_ego));
    CHECK(same_bytes(a.ego_to_cam, b.ego_to_cam));
    CHECK(a.width == b.width);
    CHECK(a.height == b.height);
  }
  // The streamed frame is the loaded frame, bit for bit: same filters, same arithmetic.
  CHECK(f.counts.raw == s.frame.counts.raw);
  CHECK(f.counts.near_range == s.frame.counts.near_range);
  CHECK(f.counts.ego_box == s.frame.counts.ego_box);
  CHECK(f.counts.kept == s.frame.counts.kept);
  CHECK(same_bytes(f.points, s.frame.points));
  CHECK(same_bytes(f.ray_origins, s.frame.ray_origins));
  CHECK(same_bytes(f.intensity, s.frame.intensity));
  CHECK(same_bytes(f.ring, s.frame.ring));
  CHECK(same_bytes(f.lidar_to_ego, s.frame.lidar_to_ego));
  // Two LiDARs: two distinct ray origins, each point with its own.
  std::set<float> origin_z;
  const float* o = f.ray_origins.data<float>();
  for (int64_t i = 0; i < f.ray_origins.size(0); ++i) origin_z.insert(o[3 * i + 2]);
  CHECK(origin_z.size() == 2);
  // The range filter removed the body returns; the ego box nothing more than a few.
  CHECK(f.counts.near_range > 0);
  CHECK(f.counts.kept > 10000);

  // The ground truth file parses back: zip local headers + npy headers, |u1 (200, 200, 16).
  const std::vector<NpyArray> gt = read_npz(dir.path() / "occupancy.npz");
  REQUIRE(gt.size() == 4);
  const char* names[3] = {"semantics", "mask_lidar", "mask_camera"};
  const std::vector<uint8_t>* want[3] = {&s.gt->semantics, &s.gt->mask_lidar, &s.gt->mask_camera};
  for (int k = 0; k < 3; ++k) {
    CHECK(gt[size_t(k)].name == names[k]);
    CHECK(gt[size_t(k)].descr == "|u1");
    CHECK(gt[size_t(k)].shape == std::vector<int64_t>{200, 200, 16});
    CHECK(gt[size_t(k)].data == *want[k]);
  }
  CHECK(gt[3].name == "ground_height");
  CHECK(gt[3].descr == "<f4");
  CHECK(gt[3].shape == std::vector<int64_t>{200, 200});
}

TEST_CASE("synth/writer/train_scenes_have_no_ground_truth") {
  const SynthSample s = generate_sample(3, 0);
  REQUIRE(s.split == Split::train);
  CHECK(!s.gt.has_value());
  TempDir dir("train");
  write_sample(s, dir.path());
  CHECK(!std::filesystem::exists(dir.path() / "occupancy.npz"));
  CHECK(std::filesystem::exists(dir.path() / "LIDAR_TOP.pcd.bin"));
  CHECK(data::load_frame(dir.path()).cameras.size() == 6);
}

TEST_CASE("synth/writer/dataset_is_byte_identical_at_any_thread_count") {
  TempDir a("ds1"), b("ds2"), c("ds3");
  write_dataset(11, 6, a.path(), {}, 1);
  write_dataset(11, 6, b.path(), {}, 2);
  const auto ta = vigt::test::tree_bytes(a.path()), tb = vigt::test::tree_bytes(b.path());
  REQUIRE(ta.size() == tb.size());
  for (const auto& entry : ta) {  // not a structured binding: clang 14 cannot capture one in CAPTURE
    const std::string& name = entry.first;
    CAPTURE(name);
    REQUIRE(tb.count(name) == 1);
    CHECK(entry.second == tb.at(name));
  }
  // 6 scenes: scene_000000..5 and the index; val/heldout ones have occupancy.npz (3, 4, 5).
  CHECK(ta.count("scenes.json") == 1);
  for (int i = 0; i < 6; ++i) CHECK(ta.count(scene_name(i) + "/calib.json") == 1);
  CHECK(ta.count("scene_000003/occupancy.npz") == 1);
  CHECK(ta.count("scene_000004/occupancy.npz") == 1);
  CHECK(ta.count("scene_000000/occupancy.npz") == 0);
  const auto index = nlohmann::json::parse(ta.at("scenes.json"));
  CHECK(index["seed"] == 11);
  CHECK(index["heldout_family"] == "waymo5");
  REQUIRE(index["scenes"].size() == 6);
  CHECK(index["scenes"][3]["family"] == "waymo5");
  CHECK(index["scenes"][3]["split"] == "heldout");
  CHECK(index["scenes"][4]["split"] == "val");
  CHECK(index["scenes"][0]["split"] == "train");
  // Another seed writes other bytes.
  write_dataset(12, 1, c.path(), {}, 1);
  CHECK(vigt::test::read_file_bytes(c.path() / "scene_000000/LIDAR_TOP.pcd.bin") !=
        ta.at("scene_000000/LIDAR_TOP.pcd.bin"));
}

TEST_CASE("synth/sample/streaming_is_thread_independent") {
  // Two threads generating different samples at once give the same bytes as one thread alone.
  const SynthSample a = generate_sample(21, 1), b = generate_sample(21, 2);
  SynthSample a2, b2;
  std::thread t1([&] { a2 = generate_sample(21, 1); }), t2([&] { b2 = generate_sample(21, 2); });
  t1.join(), t2.join();
  for (size_t c = 0; c < a.images.size(); ++c) CHECK(same_bytes(a.images[c], a2.images[c]));
  for (size_t c = 0; c < b.images.size(); ++c) CHECK(same_bytes(b.images[c], b2.images[c]));
  CHECK(same_bytes(a.frame.points, a2.frame.points));
  CHECK(same_bytes(b.frame.points, b2.frame.points));
  // Images carry content: not constant, with sky (bright, blue) and ground (darker) rows.
  const Tensor& img = a.images[0];
  const uint8_t* p = img.data<uint8_t>();
  const int64_t H = img.size(1), W = img.size(2);
  double top_b = 0, bottom_b = 0;
  for (int64_t i = 0; i < W; ++i) top_b += p[2 * H * W + i], bottom_b += p[2 * H * W + (H - 1) * W + i];
  CHECK(top_b / W > bottom_b / W);
}

TEST_CASE("synth/sample/same_for_any_openmp_thread_count") {
  // Camera rows and LiDAR rings are split over the OpenMP team (dynamic schedule); every pixel and
  // every ray is its own computation and the rings are joined in ring order, so 1, 2 and 3 threads
  // (an uneven split) give the same bytes, for RGB and depth images alike.
  const int saved = omp_get_max_threads();
  SynthConfig depth;
  depth.image_content = SynthConfig::ImageContent::depth;
  for (const SynthConfig& config : {SynthConfig{}, depth}) {
    omp_set_num_threads(1);
    const SynthSample one = generate_sample(23, 5, config);
    // Points come ring by ring, as one thread writes them (the ring is the record's 5th value).
    const LidarSweep& sweep = one.sweeps[0];
    REQUIRE(sweep.size() > 100);
    for (int64_t i = 1; i < sweep.size(); ++i) REQUIRE(sweep.points[size_t(5 * i + 4)] >= sweep.points[size_t(5 * (i - 1) + 4)]);
    for (int threads : {2, 3}) {
      CAPTURE(threads);
      omp_set_num_threads(threads);
      const SynthSample many = generate_sample(23, 5, config);
      REQUIRE(many.images.size() == one.images.size());
      for (size_t c = 0; c < one.images.size(); ++c) CHECK(same_bytes(one.images[c], many.images[c]));
      REQUIRE(many.sweeps.size() == one.sweeps.size());
      for (size_t l = 0; l < one.sweeps.size(); ++l) {
        CHECK(one.sweeps[l].points == many.sweeps[l].points);
        CHECK(one.sweeps[l].ego_hit == many.sweeps[l].ego_hit);
      }
      CHECK(same_bytes(one.frame.points, many.frame.points));
    }
  }
  omp_set_num_threads(saved);
}

TEST_CASE("synth/cli/same_command_twice_gives_identical_folders") {
  TempDir a("cli1"), b("cli2");
  const std::string exe = VIGT_SYNTH_EXE;
  const std::string cmd_a = exe + " --seed 5 --scenes 4 --out " + (a.path() / "out").string() + " > /dev/null";
  const std::string cmd_b = exe + " --seed 5 --scenes 4 --out " + (b.path() / "out").string() + " --threads 2 > /dev/null";
  REQUIRE(std::system(cmd_a.c_str()) == 0);
  REQUIRE(std::system(cmd_b.c_str()) == 0);
  const auto ta = vigt::test::tree_bytes(a.path() / "out"), tb = vigt::test::tree_bytes(b.path() / "out");
  CHECK(ta == tb);
  // N scenes and nothing else: scenes.json plus the four scene folders.
  std::set<std::string> top;
  for (const auto& e : std::filesystem::directory_iterator(a.path() / "out")) top.insert(e.path().filename().string());
  CHECK(top == std::set<std::string>{"scenes.json", "scene_000000", "scene_000001", "scene_000002", "scene_000003"});
  // Bad usage is an error with a message, not a crash.
  const std::string bad = exe + " --seed 5 --out " + (a.path() / "x").string() + " 2> /dev/null";
  CHECK(std::system(bad.c_str()) != 0);
}

TEST_CASE("synth/cli/preview_png_decodes") {
  TempDir dir("preview");
  const std::filesystem::path png = dir.path() / "preview.png";
  const std::string cmd = std::string(VIGT_SYNTH_EXE) + " --preview --seed 5 --out " + png.string() + " > /dev/null";
  REQUIRE(std::system(cmd.c_str()) == 0);
  const Tensor img = data::decode_image(png);
  // Scene 0 is nuscenes6: 6 cameras of 100 x 56 upscaled x2 in 2 columns (3 rows of 112 px plus
  // padding), then two 400 px bird's-eye views.
  CHECK(img.size(0) == 3);
  CHECK(img.size(1) == 408);
  CHECK(img.size(2) == 2 * 200 + 3 * 4 + 2 * 400 + 2 * 4);
  // It matches the in-memory preview byte for byte, and both BEV panels hold content.
  SynthConfig c;
  c.ground_truth = SynthConfig::GroundTruth::always;
  const Tensor want = render_preview(generate_sample(5, 0, c));
  CHECK(same_bytes(img, want));
  const uint8_t* p = img.data<uint8_t>();
  const int64_t H = img.size(1), W = img.size(2);
  auto distinct = [&](int64_t x0, int64_t x1) {
    std::set<int> colours;
    for (int64_t y = 0; y < H; ++y)
      for (int64_t x = x0; x < x1; ++x) colours.insert(p[y * W + x] << 16 | p[H * W + y * W + x] << 8 | p[2 * H * W + y * W + x]);
    return colours.size();
  };
  CHECK(distinct(412, 812) > 20);   // LiDAR heights
  CHECK(distinct(812, 1212) >= 5);  // semantic classes
}

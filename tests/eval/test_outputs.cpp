// Every output format is written by the code under test and opened back: PLY parsed, PNG decoded
// with stb_image, labels.npz read with the Occ3D reader.
#include <doctest/doctest.h>
#include <stb/stb_image.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <vector>

#include "data/occ3d.h"
#include "vigt/apps/evaluation.h"
#include "vigt/eval/outputs.h"
#include "vigt/eval/render.h"

using namespace vigt;
namespace fs = std::filesystem;

namespace {
fs::path temp_dir(const std::string& name) {
  fs::path d = fs::temp_directory_path() / ("vigt_test_eval_" + name + "_" + std::to_string(::getpid()));
  fs::create_directories(d);
  return d;
}
}  // namespace

TEST_CASE("outputs/PLY: binary little-endian, parsed back with its colours") {
  const fs::path dir = temp_dir("ply");
  const std::vector<float> pts = {1, 2, -1, -3.5f, 4, 2.5f, 0, 0, 0.75f};
  eval::write_ply(dir / "p.ply", pts.data(), 3);
  std::ifstream in(dir / "p.ply", std::ios::binary);
  std::string line, header;
  int64_t count = -1;
  std::vector<std::string> props;
  while (std::getline(in, line) && line != "end_header") {
    header += line + "\n";
    std::istringstream ss(line);
    std::string w;
    ss >> w;
    if (w == "element") { ss >> w >> count; }
    if (w == "property") { std::string type, name; ss >> type >> name; props.push_back(type + " " + name); }
  }
  CHECK(header.rfind("ply\nformat binary_little_endian 1.0\n", 0) == 0);
  REQUIRE(count == 3);
  CHECK(props == std::vector<std::string>{"float x", "float y", "float z", "uchar red", "uchar green", "uchar blue"});
  for (int i = 0; i < 3; ++i) {
    float xyz[3];
    unsigned char rgb[3];
    in.read(reinterpret_cast<char*>(xyz), 12);
    in.read(reinterpret_cast<char*>(rgb), 3);
    REQUIRE(in.good());
    for (int a = 0; a < 3; ++a) CHECK(xyz[a] == pts[size_t(3 * i + a)]);
    const auto c = eval::turbo((pts[size_t(3 * i + 2)] + 1.0) / 3.5);  // height colour, z in [-1, 2.5]
    for (int a = 0; a < 3; ++a) CHECK(int(rgb[a]) == int(std::lround(c[size_t(a)] * 255)));
  }
  CHECK(in.peek() == EOF);
  fs::remove_all(dir);
}

TEST_CASE("outputs/PNG: turbo images decode back with stb_image") {
  const fs::path dir = temp_dir("png");
  const std::vector<float> v = {0, 0.5f, 1, NAN, 2, -1};  // 3 x 2 map; NaN black; 2 and -1 clip
  const std::vector<uint8_t> rgb = eval::colourize(v, 0.0, 1.0);
  eval::write_png(dir / "m.png", rgb, 3, 2);
  int w = 0, h = 0, c = 0;
  unsigned char* px = stbi_load((dir / "m.png").string().c_str(), &w, &h, &c, 3);
  REQUIRE(px != nullptr);
  CHECK(w == 3);
  CHECK(h == 2);
  CHECK(std::memcmp(px, rgb.data(), rgb.size()) == 0);
  stbi_image_free(px);
  CHECK(rgb[9] == 0);                        // NaN -> black
  CHECK(rgb[12] == rgb[6]);                  // 2 clips to 1
  CHECK(rgb[15] == rgb[0]);                  // -1 clips to 0
  CHECK(int(rgb[0]) == 48);                  // turbo[0] = (0.18995, 0.07176, 0.23217) * 255 -> 48, 18, 59
  CHECK(int(rgb[1]) == 18);
  CHECK(int(rgb[2]) == 59);
  // The voxel BEV image and an occupancy render as PNG.
  std::vector<uint8_t> occ(size_t(4 * 5 * 3), 0);
  occ[size_t((0 * 5 + 0) * 3 + 2)] = 1;  // column (0, 0): top voxel occupied
  const auto bev = eval::voxel_bev_image(occ, 4, 5, 3);
  eval::write_png(dir / "bev.png", bev, 5, 4);
  px = stbi_load((dir / "bev.png").string().c_str(), &w, &h, &c, 3);
  REQUIRE(px != nullptr);
  CHECK((w == 5 && h == 4));
  // x forward is up, y left is left: voxel (0, 0) (rear right) lands bottom right.
  const size_t br = size_t((3 * 5 + 4) * 3);
  CHECK(int(px[br]) == int(std::lround(eval::turbo(1.0)[0] * 255)));
  CHECK(int(px[0]) == 0);
  stbi_image_free(px);
  fs::remove_all(dir);
}

TEST_CASE("outputs/labels.npz of predicted voxels reads back with the Occ3D reader") {
  const fs::path dir = temp_dir("npz");
  std::vector<uint8_t> occ(size_t(200 * 200 * 16), 0);
  occ[5] = 1;
  occ[200 * 16 * 7 + 3] = 1;
  apps::write_predicted_labels((dir / "labels.npz").string(), occ, nullptr);
  const data::Occ3DLabels L = data::read_occ3d_labels(dir / "labels.npz");
  CHECK(L.shape == std::array<int64_t, 3>{200, 200, 16});
  REQUIRE(L.semantics.size() == occ.size());
  for (size_t i = 0; i < occ.size(); ++i)
    if ((L.semantics[i] != 17) != (occ[i] != 0)) { FAIL("voxel " << i << " differs"); }
  CHECK(L.mask_camera == std::vector<uint8_t>(occ.size(), 1));
  fs::remove_all(dir);
}

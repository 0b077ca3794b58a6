// vigt-eval and vigt-render end to end on a micro checkpoint written by vigt-train: the interface
// the automated checks use (--weights --data --json; --weights --data --out), the JSON keys, and
// every PNG / PLY / labels.npz they write opened back.
#include <doctest/doctest.h>
#include <stb/stb_image.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "data/occ3d.h"

namespace fs = std::filesystem;

namespace {
fs::path checkpoint(const fs::path& root) {
  static fs::path made;
  if (!made.empty()) return made;
  const fs::path run = root / "run";
  const std::string cmd = std::string(VIGT_TRAIN_BIN) + " --quiet --config " + std::string(VIGT_CONFIGS_DIR) +
                          "/micro.json --data synth:seed=3,scenes=8 --seed 1 --steps 2 --threads 2 --out " + run.string() + " > /dev/null 2>&1";
  REQUIRE(std::system(cmd.c_str()) == 0);
  for (const auto& e : fs::directory_iterator(run))
    if (e.path().filename().string().rfind("ckpt-", 0) == 0) made = e.path();
  REQUIRE(!made.empty());
  return made;
}
fs::path root() {
  static const fs::path r = [] {
    fs::path d = fs::temp_directory_path() / ("vigt_test_eval_cli_" + std::to_string(::getpid()));
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
  }();
  return r;
}
}  // namespace

TEST_CASE("cli/vigt-eval writes the metrics JSON per rig family and overall") {
  const fs::path ck = checkpoint(root()), js = root() / "m.json";
  // Config from the checkpoint's metadata; 2 frames (one val, one held-out scene); --drop-cameras.
  const std::string cmd = std::string(VIGT_EVAL_BIN) + " --weights " + ck.string() + " --data synth:seed=3,scenes=8,res=28 --json " +
                          js.string() + " --rays 256 --drop-cameras 1 --threads 2 > " + (root() / "eval.txt").string() + " 2>&1";
  REQUIRE(std::system(cmd.c_str()) == 0);
  nlohmann::json j;
  std::ifstream(js) >> j;
  for (const char* key : {"absrel", "chamfer", "f1", "iou", "f1_nonground", "iou_nonground", "absrel_object", "chamfer_object",
                          "absrel_visible", "chamfer_visible", "visible_fraction"}) {
    CAPTURE(key);
    REQUIRE(j.contains(key));
    CHECK(j[key].contains("overall"));
  }
  CHECK(j["absrel"]["overall"].is_number());
  CHECK(j["f1"]["overall"].is_number());
  CHECK(j["frames"]["overall"].get<double>() == 5);  // of 8 scenes: 4, 5, 6 val; 3, 7 held out (waymo5)
  CHECK(j["absrel"].contains("waymo5"));
  CHECK(j["absrel_visible"]["overall"].is_number());
  CHECK(j["absrel_visible"].contains("waymo5"));
  // waymo5 has no rear camera: fewer of its returns are camera-visible than nuscenes6's (all round).
  CHECK(j["visible_fraction"]["waymo5"].get<double>() < j["visible_fraction"]["nuscenes6"].get<double>());
  CHECK(j.contains("drop_cameras"));
  std::ifstream t(root() / "eval.txt");
  const std::string text((std::istreambuf_iterator<char>(t)), std::istreambuf_iterator<char>());
  CHECK(text.find("Table 2") != std::string::npos);
  CHECK(text.find("Table 1") != std::string::npos);
  // Bad input: a clear error, non-zero exit.
  CHECK(std::system((std::string(VIGT_EVAL_BIN) + " --weights /nonexistent.safetensors --data synth:seed=1 > /dev/null 2>&1").c_str()) != 0);
}

TEST_CASE("cli/vigt-render writes PLY, PNG and labels.npz that open back") {
  const fs::path ck = checkpoint(root()), out = root() / "render";
  const std::string cmd = std::string(VIGT_RENDER_BIN) + " --weights " + ck.string() + " --data synth:seed=3,scenes=8,res=28 --out " +
                          out.string() + " --rays 512 --image 64 --threads 2 > /dev/null 2>&1";
  REQUIRE(std::system(cmd.c_str()) == 0);
  const fs::path d = out / "scene_000003";  // the first val / held-out scene
  for (const char* png : {"depth.png", "bev.png", "occupancy.png", "occupancy_slice.png", "voxels_bev.png", "attention_cam0.png",
                          "attention_bev_to_cam0.png"}) {
    CAPTURE(png);
    int w = 0, h = 0, c = 0;
    unsigned char* px = stbi_load((d / png).string().c_str(), &w, &h, &c, 3);
    REQUIRE(px != nullptr);
    CHECK(w > 0);
    CHECK(h > 0);
    stbi_image_free(px);
  }
  for (const char* ply : {"rendered.ply", "lidar.ply"}) {
    std::ifstream in(d / ply, std::ios::binary);
    std::string line;
    int64_t n = -1;
    while (std::getline(in, line) && line != "end_header")
      if (line.rfind("element vertex ", 0) == 0) n = std::stoll(line.substr(15));
    CHECK(n == 512);
    const auto body = fs::file_size(d / ply) - size_t(in.tellg());
    CHECK(body == size_t(n) * 15);
  }
  const vigt::data::Occ3DLabels L = vigt::data::read_occ3d_labels(d / "labels.npz");
  CHECK(L.semantics.size() == 200 * 200 * 16);
}

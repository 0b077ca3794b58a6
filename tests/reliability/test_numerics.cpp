// Numerical robustness (issue 10): degenerate but legal inputs give finite losses, gradients and
// occupancies; impossible ones (no LiDAR return inside the ROI, a zero learning rate) give a clear
// message; an extreme learning rate either trains on finite numbers or stops with the NaN guard's
// message, and the weights it leaves still give finite occupancy.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "autograd/ops/ops.h"
#include "data/data_error.h"
#include "nn/optim.h"
#include "reliability/child_process.h"
#include "vigt/apps/checkpoint.h"
#include "vigt/apps/dataset.h"
#include "vigt/apps/evaluation.h"
#include "vigt/apps/training.h"

namespace fs = std::filesystem;
using namespace vigt;

namespace {

const std::string kConfig = std::string(VIGT_CONFIGS_DIR) + "/micro.json";
const std::string kData = "synth:seed=1,scenes=8";

struct Setup {
  model::ViGTConfig mcfg = model::ViGTConfig::from_file(kConfig);
  apps::TrainConfig tcfg = apps::TrainConfig::from_file(kConfig);
  std::unique_ptr<apps::FrameSource> source = apps::open_source(kData);
  int64_t index = source->indices("train").at(0);
  data::Frame frame = source->frame(index);
  model::ViGT model{mcfg, 1};
};

bool all_finite(const Tensor& t) {
  const Tensor c = contiguous_copy(cast(t, DType::f64));
  const double* p = c.data<double>();
  for (int64_t i = 0; i < c.numel(); ++i)
    if (!std::isfinite(p[i])) return false;
  return true;
}

// One training step's loss and gradients, and inference's occupancy, on `frame`: all finite, and
// the occupancy a probability.
void check_finite_train_and_infer(Setup& s, const data::Frame& frame) {
  const apps::TrainSample sample = apps::make_sample(frame, s.source->info(s.index), s.mcfg.image_short_side, s.tcfg, 1, 0);
  const apps::Batch batch = apps::collate({sample});
  for (const Tensor& p : s.model.parameters(true)) p.set_grad(Tensor());
  Tensor loss = apps::forward_loss(s.model, batch);
  backward(loss);
  INFO("loss " << loss.item());
  CHECK(std::isfinite(loss.item()));
  const double g = nn::grad_norm(s.model.parameters(true));
  INFO("gradient norm " << g);
  CHECK(std::isfinite(g));
  CHECK(g > 0);  // the step would move the weights: the gradient did not vanish
  NoGradGuard no_grad;
  const Tensor bev = s.model.encode({apps::frame_cameras(frame, s.mcfg.image_short_side)});
  const Tensor occ = s.model.occupancy(bev, batch.queries);
  CHECK(all_finite(occ));
  CHECK(to_vector(min(occ)).at(0) >= 0.0);
  CHECK(to_vector(max(occ)).at(0) <= 1.0);
}

fs::path fresh_dir(const std::string& name) {
  fs::path d = fs::temp_directory_path() / ("vigt_test_numerics_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

}  // namespace

TEST_CASE("numerics/all-black and saturated images train and infer on finite numbers") {
  Setup s;
  for (const uint8_t level : {uint8_t(0), uint8_t(255)}) {
    INFO("every pixel " << int(level));
    data::Frame f = s.frame;
    for (auto& cam : f.cameras) cam.image = full(cam.image.shape(), double(level), DType::u8);
    check_finite_train_and_infer(s, f);
  }
}

TEST_CASE("numerics/a single camera trains and infers on finite numbers") {
  Setup s;
  data::Frame f = s.frame;
  REQUIRE(f.cameras.size() > 1);
  f.cameras = {s.frame.cameras.at(size_t(s.frame.front_camera_idx))};
  f.front_camera_idx = 0;
  check_finite_train_and_infer(s, f);
}

TEST_CASE("numerics/a sweep with no return inside the ROI is refused with a clear message") {
  Setup s;
  data::Frame f = s.frame;
  // Every return 500 m ahead: far outside the +-40 m ROI, but the rays still cross it.
  f.points = add(f.points, from_vector(std::vector<double>{500, 0, 0}, {1, 3}));
  std::string message;
  try {
    apps::make_sample(f, s.source->info(s.index), s.mcfg.image_short_side, s.tcfg, 1, 0);
  } catch (const data::DataError& e) {
    message = e.what();
  }
  MESSAGE("error: " << message);
  CHECK(message.find(s.source->info(s.index).name) == 0);  // names the sample
  CHECK(message.find("no LiDAR return inside the ROI") != std::string::npos);
  // Without positives asked for, the rays that cross the ROI still give free-space queries.
  s.tcfg.queries.positives = 0;
  s.tcfg.queries.symmetric_fraction = 0;
  const apps::TrainSample sample = apps::make_sample(f, s.source->info(s.index), s.mcfg.image_short_side, s.tcfg, 1, 0);
  CHECK(sample.labels.numel() == s.tcfg.queries.negatives);
  CHECK(to_vector(max(sample.labels)).at(0) == 0.0);
}

TEST_CASE("numerics/learning rate 0 is refused with a clear message") {
  std::string message;
  try {
    apps::TrainConfig::from_json_text(R"({"train": {"lr": 0}})", "lr0.json");
  } catch (const std::runtime_error& e) {
    message = e.what();
  }
  MESSAGE("error: " << message);
  CHECK(message.find("lr0.json: train:") == 0);
  CHECK(message.find("lr > 0") != std::string::npos);
}

TEST_CASE("numerics/learning rate 1e3: finite numbers or the NaN guard's message, and the weights left give finite occupancy") {
  const fs::path d = fresh_dir("lr1e3");
  nlohmann::json cfg;
  std::ifstream(kConfig) >> cfg;
  cfg["train"]["lr"] = 1e3;
  cfg["train"]["warmup_fraction"] = 0.0;
  cfg["train"]["max_bad_steps"] = 2;
  cfg["train"]["val_every"] = 0;
  cfg["train"]["checkpoint_every"] = 1;
  std::ofstream(d / "lr1e3.json") << cfg.dump();
  const fs::path log = d / "log.txt";
  const int code = test::wait_exit(test::spawn({VIGT_TRAIN_BIN, "--quiet", "--config", (d / "lr1e3.json").string(), "--data", kData,
                                                "--steps", "6", "--seed", "1", "--threads", "2", "--out", (d / "run").string()},
                                               log));
  const std::string text = test::read_all(log);
  MESSAGE("exit code " << code << "; vigt-train said:\n" << text);
  // Every step either trained on finite numbers or was skipped by the guard.
  std::ifstream in(d / "run" / "metrics.jsonl");
  std::string line;
  int64_t steps = 0, skipped = 0;
  while (std::getline(in, line)) {
    const auto j = nlohmann::json::parse(line);
    ++steps;
    if (j.at("skipped").get<bool>()) ++skipped;
    else CHECK(std::isfinite(j.at("loss").get<double>()));
  }
  if (code == 0) {
    CHECK(steps == 6);
  } else {
    CHECK(code == 1);
    CHECK(text.find("non-finite steps (train.max_bad_steps = 2); lower the learning rate") != std::string::npos);
    CHECK(skipped == 2);  // the third non-finite step stops the run before its metrics line
  }
  // The newest checkpoint holds only weights of finite steps: inference on them is finite.
  const auto ckpts = apps::list_checkpoints(d / "run");
  REQUIRE(!ckpts.empty());
  std::unique_ptr<model::ViGT> m = apps::load_model(ckpts.back().string(), "");
  Setup s;
  NoGradGuard no_grad;
  const Tensor bev = m->encode({apps::frame_cameras(s.frame, s.mcfg.image_short_side)});
  const Tensor q = from_vector(std::vector<double>{0, 0, 0, 10, 5, 1, -30, 20, 4}, {1, 3, 3});
  const Tensor occ = m->occupancy(bev, q);
  INFO("occupancy " << to_vector(occ)[0] << " " << to_vector(occ)[1] << " " << to_vector(occ)[2]);
  CHECK(all_finite(occ));
  fs::remove_all(d);
}

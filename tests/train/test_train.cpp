// vigt-train end to end at micro size: the loss falls, the same seed repeats the same curve at
// any thread count, an interrupted and resumed run equals the uninterrupted one bit for bit, and
// the AdamW/schedule/clipping pieces it uses are tested in tests/nn.
#include <doctest/doctest.h>

#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "vigt/apps/checkpoint.h"

namespace fs = std::filesystem;

namespace {

const std::string kData = "synth:seed=3,scenes=8";

fs::path fresh_dir(const std::string& name) {
  fs::path d = fs::temp_directory_path() / ("vigt_test_train_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  return d;
}

int run(const std::string& args) {
  const std::string cmd = std::string(VIGT_TRAIN_BIN) + " --quiet " + args + " > /dev/null 2>&1";
  return std::system(cmd.c_str());
}

// rc and everything the binary printed (stdout and stderr).
std::pair<int, std::string> run_capture(const std::string& args, const fs::path& log) {
  const std::string cmd = std::string(VIGT_TRAIN_BIN) + " --quiet " + args + " > " + log.string() + " 2>&1";
  const int rc = std::system(cmd.c_str());
  std::ifstream in(log);
  return {rc, std::string(std::istreambuf_iterator<char>(in), {})};
}

std::string base_args(const fs::path& out, int steps, int threads) {
  return "--config " + std::string(VIGT_CONFIGS_DIR) + "/micro.json --data " + kData + " --seed 5 --steps " + std::to_string(steps) +
         " --threads " + std::to_string(threads) + " --out " + out.string();
}

// The metrics' loss and grad-norm columns, bit for bit (as JSON numbers round-trip doubles).
std::vector<std::pair<double, double>> curve(const fs::path& dir) {
  std::ifstream in(dir / "metrics.jsonl");
  std::vector<std::pair<double, double>> out;
  std::string line;
  int64_t expect = 0;
  while (std::getline(in, line)) {
    auto j = nlohmann::json::parse(line);
    REQUIRE(j.at("step").get<int64_t>() == expect++);
    REQUIRE(j.contains("lr"));
    REQUIRE(j.at("data_s").get<double>() >= 0);
    REQUIRE(j.at("data_s").get<double>() <= j.at("time_s").get<double>());
    out.emplace_back(j.at("loss").get<double>(), j.at("grad_norm").get<double>());
  }
  return out;
}

}  // namespace

TEST_CASE("train/the loss falls on synthetic data (micro, 40 steps)") {
  const fs::path d = fresh_dir("falls");
  REQUIRE(run(base_args(d, 40, 2)) == 0);
  const auto c = curve(d);
  REQUIRE(c.size() == 40);
  double first = 0, last = 0;
  for (int i = 0; i < 5; ++i) first += c[i].first / 5;
  for (int i = 35; i < 40; ++i) last += c[i].first / 5;
  MESSAGE("mean loss of steps 0-4: " << first << ", of steps 35-39: " << last);
  // BCE starts near log 2 = 0.693 on balanced labels; learning the free-space/surface structure
  // of the rays must bring it clearly below (a 10 % drop is far outside the step-to-step noise
  // of 1024 queries, about 0.02).
  CHECK(last < 0.9 * first);
  CHECK(fs::exists(d / "summary.json"));
  {  // the time split: every phase present, none negative, together no more than the run's wall time
    std::ifstream sin(d / "summary.json");
    const auto summary = nlohmann::json::parse(sin);
    REQUIRE(summary.contains("time_split_s"));
    double phases = 0;
    for (const char* k : {"data", "compute", "comm_wait", "optimizer", "validation", "checkpoint"}) {
      const double t = summary["time_split_s"].at(k).get<double>();
      CHECK(t >= 0);
      phases += t;
    }
    CHECK(summary["time_split_s"]["compute"].get<double>() > 0);
    CHECK(phases <= summary["seconds"].get<double>());
  }
  CHECK(fs::exists(d / "best.safetensors"));
  CHECK(vigt::apps::list_checkpoints(d).size() == 2);  // keep_last = 2
  // The last step validates: loss, and depth rendered along the validation frames' LiDAR rays.
  std::ifstream in(d / "metrics.jsonl");
  std::string line, last_line;
  while (std::getline(in, line)) last_line = line;
  const auto j = nlohmann::json::parse(last_line);
  REQUIRE(j.contains("val_absrel"));
  REQUIRE(j.contains("val_chamfer"));
  const double absrel = j["val_absrel"].get<double>(), chamfer = j["val_chamfer"].get<double>();
  CHECK(std::isfinite(absrel));
  CHECK(absrel > 0);  // a 40-step micro model is not exact
  CHECK(absrel < 5);  // rendered depths stay inside the ROI: |d - r| / r is bounded
  CHECK(std::isfinite(chamfer));
  CHECK(chamfer > 0);
  fs::remove_all(d);
}

TEST_CASE("train/same seed, same curve, at 1 and 2 threads") {
  const fs::path a = fresh_dir("t1"), b = fresh_dir("t2");
  REQUIRE(run(base_args(a, 6, 1)) == 0);
  REQUIRE(run(base_args(b, 6, 2)) == 0);
  const auto ca = curve(a), cb = curve(b);
  REQUIRE(ca.size() == 6);
  CHECK(ca == cb);
  fs::remove_all(a);
  fs::remove_all(b);
}

TEST_CASE("train/interrupted and resumed equals uninterrupted, bit for bit") {
  const fs::path whole = fresh_dir("whole"), parts = fresh_dir("parts");
  REQUIRE(run(base_args(whole, 12, 2)) == 0);
  // Interrupted at step 5 (as Ctrl-C would: checkpoint, exit 130), then resumed.
  REQUIRE(WEXITSTATUS(run(base_args(parts, 12, 2) + " --stop-after 5")) == 130);
  REQUIRE(curve(parts).size() == 5);
  REQUIRE(run("--resume " + parts.string() + " --steps 12 --threads 2") == 0);
  const auto cw = curve(whole), cp = curve(parts);
  REQUIRE(cw.size() == 12);
  CHECK(cw == cp);
  // The final weights agree too.
  const auto mw = vigt::apps::read_checkpoint_meta(vigt::apps::checkpoint_path(whole, 12));
  const auto mp = vigt::apps::read_checkpoint_meta(vigt::apps::checkpoint_path(parts, 12));
  CHECK(mw.optimizer_steps == mp.optimizer_steps);
  std::ifstream fa(vigt::apps::checkpoint_path(whole, 12), std::ios::binary), fb(vigt::apps::checkpoint_path(parts, 12), std::ios::binary);
  std::string sa((std::istreambuf_iterator<char>(fa)), {}), sb((std::istreambuf_iterator<char>(fb)), {});
  CHECK(sa == sb);  // same tensors, same metadata: byte-identical checkpoint files
  fs::remove_all(whole);
  fs::remove_all(parts);
}

TEST_CASE("train/non-finite steps are skipped with a warning, then the run stops with a clear message") {
  // An absurd learning rate blows the weights up within a step or two; every later step is
  // non-finite: those are skipped (no optimizer update) until max_bad_steps is exceeded.
  const fs::path d = fresh_dir("nan");
  fs::create_directories(d);
  nlohmann::json cfg;
  std::ifstream(std::string(VIGT_CONFIGS_DIR) + "/micro.json") >> cfg;
  cfg["train"]["lr"] = 1e30;
  cfg["train"]["warmup_fraction"] = 0.0;
  cfg["train"]["max_bad_steps"] = 2;
  cfg["train"]["clip_grad_norm"] = 0.0;
  std::ofstream(d / "huge_lr.json") << cfg.dump();
  const std::string log = (d / "log.txt").string();
  const std::string cmd = std::string(VIGT_TRAIN_BIN) + " --quiet --config " + (d / "huge_lr.json").string() + " --data " + kData +
                          " --steps 12 --seed 1 --threads 2 --out " + (d / "run").string() + " > " + log + " 2>&1";
  CHECK(WEXITSTATUS(std::system(cmd.c_str())) == 1);
  std::ifstream in(log);
  const std::string text((std::istreambuf_iterator<char>(in)), {});
  CHECK(text.find("step skipped") != std::string::npos);
  CHECK(text.find("stopping: 3 non-finite steps") != std::string::npos);
  fs::remove_all(d);
}

TEST_CASE("train/clear errors for bad arguments") {
  const fs::path d = fresh_dir("bad");
  CHECK(run("--config /nonexistent.json --data " + kData + " --out " + d.string()) != 0);
  CHECK(run("--config " + std::string(VIGT_CONFIGS_DIR) + "/micro.json --data synth:seed=1,scens=3 --out " + d.string()) != 0);
  CHECK(run("--resume " + d.string()) != 0);  // nothing to resume
  const fs::path log = fs::temp_directory_path() / ("vigt_test_train_bad_" + std::to_string(::getpid()) + ".log");
  {
    const auto [rc, out] = run_capture(base_args(d, 1, 1) + " --tf32", log);
    CHECK(rc != 0);
    CHECK(out.find("--tf32 needs --device cuda") != std::string::npos);
  }
  {
    const auto [rc, out] = run_capture(base_args(d, 1, 1) + " --bf16", log);
    CHECK(rc != 0);
    CHECK(out.find("--bf16 needs --device cuda") != std::string::npos);
  }
  CHECK(run(base_args(d, 1, 1) + " --device tpu") != 0);
  {
    // Where there is no GPU (CI) or no CUDA in the build, --device cuda says so; on a GPU it trains.
    const auto result = run_capture(base_args(d, 1, 1) + " --device cuda", log);
    const std::string& out = result.second;  // not a structured binding: clang 14 cannot capture one in CHECK_MESSAGE
    if (result.first != 0) CHECK_MESSAGE(out.find("CUDA") != std::string::npos, out);
  }
  fs::remove(log);
  fs::remove_all(d);
}

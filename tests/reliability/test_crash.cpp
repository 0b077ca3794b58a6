// Crash safety of vigt-train (issue 10): SIGKILL at random moments and in the middle of checkpoint
// writes, many times; after every kill each checkpoint in the run folder loads, and the run resumed
// over and over ends with the uninterrupted run's loss curve and final checkpoint, bit for bit. A
// full disk while a checkpoint is written gives a clear error and keeps the previous checkpoint.
#include <doctest/doctest.h>

#include <chrono>
#include <csignal>
#include <cmath>
#include <cstring>
#include <nlohmann/json.hpp>
#include <random>
#include <thread>

#include "nn/optim.h"
#include "reliability/child_process.h"
#include "tensor/safetensors.h"
#include "vigt/apps/checkpoint.h"
#include "vigt/apps/train_config.h"
#include "vigt/config.h"

namespace fs = std::filesystem;
using namespace vigt;
using vigt::test::exited;
using vigt::test::read_all;
using vigt::test::spawn;
using vigt::test::wait_exit;

namespace {

const std::string kData = "synth:seed=1,scenes=8";

fs::path fresh_dir(const std::string& name) {
  fs::path d = fs::temp_directory_path() / ("vigt_test_crash_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

// configs/micro.json with a checkpoint after every step (so kills land in checkpoint writes often)
// and a validation every 3 steps (best.safetensors is written mid-run too).
fs::path write_config(const fs::path& dir, int steps, int val_every = 3) {
  nlohmann::json cfg;
  std::ifstream(std::string(VIGT_CONFIGS_DIR) + "/micro.json") >> cfg;
  cfg["train"]["steps"] = steps;
  cfg["train"]["checkpoint_every"] = 1;
  cfg["train"]["keep_last"] = 2;
  cfg["train"]["val_every"] = val_every;
  cfg["train"]["val_samples"] = 1;
  const fs::path p = dir / "crash.json";
  std::ofstream(p) << cfg.dump(2);
  return p;
}

std::vector<std::string> fresh_args(const fs::path& config, const fs::path& out) {
  return {VIGT_TRAIN_BIN, "--quiet", "--config", config.string(), "--data", kData, "--seed", "7", "--threads", "1", "--out", out.string()};
}
std::vector<std::string> resume_args(const fs::path& out) { return {VIGT_TRAIN_BIN, "--quiet", "--resume", out.string(), "--threads", "1"}; }

// metrics.jsonl without its timing columns and the gradient norm: one string per step, doubles
// printed to round-trip precision, so equal strings mean bit-equal losses, learning rates,
// validation losses and skip flags. The gradient norms come apart (grad_norms()).
std::vector<std::string> curve(const fs::path& dir) {
  std::ifstream in(dir / "metrics.jsonl");
  std::vector<std::string> out;
  std::string line;
  while (std::getline(in, line)) {
    nlohmann::json j = nlohmann::json::parse(line);
    for (const char* k : {"time_s", "data_s", "samples_per_s", "gflops", "mfu", "grad_norm"}) j.erase(k);
    out.push_back(j.dump());
  }
  return out;
}
std::vector<double> grad_norms(const fs::path& dir) {
  std::ifstream in(dir / "metrics.jsonl");
  std::vector<double> out;
  std::string line;
  while (std::getline(in, line)) out.push_back(nlohmann::json::parse(line).at("grad_norm").get<double>());
  return out;
}

// Two checkpoints hold the same tensors and metadata; returns how many tensors are not bit-equal
// and, in `worst`, the largest |a - b| / |a| (L2 over the tensor) among them.
int checkpoints_differ(const fs::path& a, const fs::path& b, double& worst) {
  const SafetensorsFile fa = SafetensorsFile::open(a.string()), fb = SafetensorsFile::open(b.string());
  CHECK(fa.metadata() == fb.metadata());
  REQUIRE(fa.names() == fb.names());
  int not_bit_equal = 0;
  worst = 0;
  for (const std::string& n : fa.names()) {
    const Tensor ta = fa.get(n), tb = fb.get(n);
    REQUIRE(ta.shape() == tb.shape());
    const size_t bytes = size_t(ta.numel()) * ta.element_size();
    if (std::memcmp(ta.raw_data(), tb.raw_data(), bytes) == 0) continue;
    ++not_bit_equal;
    const auto va = to_vector(ta), vb = to_vector(tb);
    double diff = 0, norm = 0;
    for (size_t i = 0; i < va.size(); ++i) diff += (va[i] - vb[i]) * (va[i] - vb[i]), norm += va[i] * va[i];
    worst = std::max(worst, std::sqrt(diff) / std::max(std::sqrt(norm), 1e-30));
  }
  return not_bit_equal;
}

// Temp files of an interrupted write by process `pid` (save_safetensors names them
// .<target>.tmp.<pid>.<n>).
std::vector<fs::path> temp_files_of(const fs::path& dir, pid_t pid) {
  std::vector<fs::path> out;
  const std::string tag = ".tmp." + std::to_string(pid) + ".";
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.path().filename().string().find(tag) != std::string::npos) out.push_back(e.path());
  return out;
}

// Temp files of any writer (a write that failed cleanly removes its own).
std::vector<fs::path> any_temp_files(const fs::path& dir) {
  std::vector<fs::path> out;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.path().filename().string().find(".tmp") != std::string::npos) out.push_back(e.path());
  return out;
}

// Every checkpoint file in `dir` opens as a complete checkpoint (none was ever renamed into place
// half-written), and the newest loads into a model and optimizer, as --resume will load it.
struct CheckpointChecker {
  model::ViGTConfig mcfg = model::ViGTConfig::from_file(std::string(VIGT_CONFIGS_DIR) + "/micro.json");
  model::ViGT model{mcfg, 0};
  nn::AdamW optimizer{nn::decay_groups(model, 0.05), {1e-3, 0.9, 0.999, 1e-8}};
  CheckpointChecker() {
    model.freeze("model.encoder.cam_encoder.backbone.cls_token");  // as vigt-train does
    model.freeze("model.encoder.cam_encoder.backbone.mask_token");
    optimizer = nn::AdamW(nn::decay_groups(model, 0.05), {1e-3, 0.9, 0.999, 1e-8});
  }
  // Returns the newest checkpoint's step (-1 when there is none yet).
  int64_t check(const fs::path& dir) {
    for (const auto& e : fs::directory_iterator(dir)) {
      const std::string n = e.path().filename().string();
      if ((n.rfind("ckpt-", 0) == 0 || n == "best.safetensors") && e.path().extension() == ".safetensors") {
        INFO("checkpoint file " << e.path());
        CHECK_NOTHROW(apps::read_checkpoint_meta(e.path()));
      }
    }
    const auto all = apps::list_checkpoints(dir);
    if (all.empty()) return -1;
    apps::CheckpointMeta meta;
    INFO("newest checkpoint " << all.back());
    REQUIRE_NOTHROW(meta = apps::load_checkpoint(all.back(), model, &optimizer));
    return meta.step;
  }
};

}  // namespace

TEST_CASE("crash/SIGKILL at random moments and mid-checkpoint: every checkpoint loads, resume repeats the run bit for bit") {
  constexpr int kSteps = 10, kRandomKills = 10, kWriteKills = 8;
  const fs::path root = fresh_dir("kill");
  const fs::path config = write_config(root, kSteps), ref = root / "ref", run = root / "run", log = root / "log.txt";

  // The uninterrupted run, timed: random kill moments are drawn over its duration.
  const auto t0 = std::chrono::steady_clock::now();
  REQUIRE(wait_exit(spawn(fresh_args(config, ref), log)) == 0);
  const double ref_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const auto ref_curve = curve(ref);
  REQUIRE(ref_curve.size() == size_t(kSteps));

  const unsigned seed = std::random_device{}();
  MESSAGE("uninterrupted run " << ref_seconds << " s; kill schedule seed " << seed);
  std::mt19937 rng(seed);
  CheckpointChecker checker;
  int random_kills = 0, write_kills = 0, interrupted_writes = 0, attempts = 0;
  bool finished = false;
  fs::create_directories(run);
  while (!finished) {
    REQUIRE(++attempts < 200);  // a run that never finishes
    const bool resume = !apps::list_checkpoints(run).empty();
    const pid_t pid = spawn(resume ? resume_args(run) : fresh_args(config, run), log);
    const bool kill_in_write = write_kills < kWriteKills && (random_kills >= kRandomKills || attempts % 2 == 0);
    const bool kill_at_random = !kill_in_write && random_kills < kRandomKills;
    int code = -1;
    bool killed = false;
    if (kill_in_write) {
      // Kill once a checkpoint's temp file exists, after 0-3 ms more: somewhere between creating
      // it, writing the tensors, fsync and the rename.
      std::uniform_int_distribution<int> extra_us(0, 3000);
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
      while (!(finished = exited(pid, code)) && std::chrono::steady_clock::now() < deadline) {
        if (!temp_files_of(run, pid).empty()) {
          std::this_thread::sleep_for(std::chrono::microseconds(extra_us(rng)));
          killed = true;
          break;
        }
        std::this_thread::sleep_for(std::chrono::microseconds(100));
      }
      if (!finished) killed = true;
    } else if (kill_at_random) {
      std::uniform_real_distribution<double> at(0.0, ref_seconds / 4);
      const auto when = std::chrono::steady_clock::now() + std::chrono::duration<double>(at(rng));
      while (!(finished = exited(pid, code)) && std::chrono::steady_clock::now() < when)
        std::this_thread::sleep_for(std::chrono::microseconds(500));
      killed = !finished;
    }
    if (killed) {
      ::kill(pid, SIGKILL);
      code = wait_exit(pid);
      if (code == 0) {
        finished = true;  // it ended by itself just before the signal
      } else {
        REQUIRE(code == 128 + SIGKILL);
        (kill_in_write ? write_kills : random_kills)++;
        if (!temp_files_of(run, pid).empty()) ++interrupted_writes;  // the kill beat the rename
      }
    } else if (!finished) {
      code = wait_exit(pid);
      finished = true;
    }
    if (finished) {
      INFO(read_all(log));
      REQUIRE(code == 0);
    }
    checker.check(run);
  }
  MESSAGE(attempts << " launches: " << random_kills << " kills at random moments, " << write_kills << " during checkpoint writes ("
                   << interrupted_writes << " before the temp file was renamed into place)");
  // Most launches are killed (a resumed run can finish before its quota of kills is used up).
  CHECK(random_kills >= kRandomKills / 2);
  CHECK(write_kills >= kWriteKills / 2);
  // The schedule must really have interrupted writes, or the test proves nothing about them.
  CHECK(interrupted_writes >= 3);
  // The interrupted run's history equals the uninterrupted one, bit for bit: every step's loss,
  // learning rate, validation loss and gradient norm, and the final and best weights (the
  // determinism contract; test_resume_determinism.cpp holds the one place it once broke).
  const auto run_curve = curve(run);
  REQUIRE(run_curve.size() == ref_curve.size());
  for (size_t i = 0; i < run_curve.size(); ++i) {
    INFO("metrics line " << i << "\n  interrupted:   " << run_curve[i] << "\n  uninterrupted: " << ref_curve[i]);
    CHECK(run_curve[i] == ref_curve[i]);
  }
  const auto gr = grad_norms(run), gu = grad_norms(ref);
  int grad_norms_bit_equal = 0;
  double worst_norm = 0, worst_ckpt = 0, worst_best = 0;
  for (size_t i = 0; i < gr.size(); ++i) {
    worst_norm = std::max(worst_norm, std::abs(gr[i] - gu[i]) / gu[i]);
    grad_norms_bit_equal += gr[i] == gu[i];
  }
  const int ckpt_differ = checkpoints_differ(apps::checkpoint_path(run, kSteps), apps::checkpoint_path(ref, kSteps), worst_ckpt);
  const int best_differ = checkpoints_differ(run / "best.safetensors", ref / "best.safetensors", worst_best);
  MESSAGE(grad_norms_bit_equal << " of " << gr.size() << " gradient norms bit-equal (worst relative difference " << worst_norm
                               << "); final checkpoint: " << ckpt_differ << " tensors not bit-equal (worst relative L2 " << worst_ckpt
                               << "), best.safetensors: " << best_differ << " (" << worst_best << ")");
  CHECK(grad_norms_bit_equal == int(gr.size()));
  CHECK(ckpt_differ == 0);
  CHECK(best_differ == 0);
  fs::remove_all(root);
}

TEST_CASE("crash/a full disk during a checkpoint write: clear error, the previous file stays") {
  // RLIMIT_FSIZE (SIGXFSZ ignored) makes write() fail with EFBIG once a file would pass the limit,
  // as a full disk makes it fail with ENOSPC: save_safetensors takes the same path for both.
  const fs::path dir = fresh_dir("fsize");
  const fs::path path = dir / "weights.safetensors";
  save_safetensors(path.string(), {{"w", full({4}, 1.0)}});
  const std::string before = read_all(path);
  rlimit old{};
  REQUIRE(::getrlimit(RLIMIT_FSIZE, &old) == 0);
  const auto old_handler = std::signal(SIGXFSZ, SIG_IGN);
  const rlimit small{16 * 1024, old.rlim_max};
  REQUIRE(::setrlimit(RLIMIT_FSIZE, &small) == 0);
  std::string message;
  try {
    save_safetensors(path.string(), {{"w", full({64 * 1024}, 2.0)}});  // 256 KiB
  } catch (const SafetensorsError& e) {
    message = e.what();
  }
  ::setrlimit(RLIMIT_FSIZE, &old);
  std::signal(SIGXFSZ, old_handler);
  MESSAGE("error: " << message);
  CHECK(message.find(path.string()) != std::string::npos);
  CHECK(message.find(std::strerror(EFBIG)) != std::string::npos);
  CHECK(message.find("previous file at this path is unchanged") != std::string::npos);
  CHECK(read_all(path) == before);
  CHECK(load_safetensors(path.string()).at("w").numel() == 4);
  for (const auto& e : fs::directory_iterator(dir)) CHECK(e.path() == path);  // no temp file left
  fs::remove_all(dir);
}

TEST_CASE("crash/vigt-train on a full disk: stops with the error, the last checkpoint loads, resume finishes") {
  const fs::path root = fresh_dir("disk");
  const fs::path config = write_config(root, 4, 0), run = root / "run", log = root / "log.txt";
  auto args = fresh_args(config, run);
  args.insert(args.end(), {"--steps", "2"});
  REQUIRE(wait_exit(spawn(args, log)) == 0);
  const fs::path last = apps::checkpoint_path(run, 2);
  const std::string last_bytes = read_all(last);
  REQUIRE(!last_bytes.empty());
  // Room for the metrics lines but not for another checkpoint.
  auto resume = resume_args(run);
  resume.insert(resume.end(), {"--steps", "4"});
  fs::remove(log);
  const int code = wait_exit(spawn(resume, log, rlim_t(last_bytes.size() / 2)));
  const std::string text = read_all(log);
  MESSAGE("vigt-train said: " << text);
  CHECK(code == 1);
  CHECK(text.find("vigt-train: error: safetensors: " + apps::checkpoint_path(run, 3).string() + ": write failed: " +
                  std::strerror(EFBIG)) != std::string::npos);
  CHECK(read_all(last) == last_bytes);
  CheckpointChecker checker;
  CHECK(checker.check(run) == 2);
  CHECK(any_temp_files(run).empty());
  // With room again, the run resumes from step 2 and finishes.
  REQUIRE(wait_exit(spawn(resume, log)) == 0);
  CHECK(checker.check(run) == 4);
  CHECK(curve(run).size() == 4);
  fs::remove_all(root);
}

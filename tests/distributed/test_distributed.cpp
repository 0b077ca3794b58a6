// vigt-train data parallel under mpirun: 2 CPU ranks at batch b train the same model as 1 process
// at batch 2b, resume works at another rank count, and a mismatched, stuck or dead rank ends the
// job with a message instead of a hang. Every case is skipped (with a message) when this build has
// no MPI or mpirun is not installed.
#include <doctest/doctest.h>

#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "tensor/safetensors.h"
#include "vigt/apps/checkpoint.h"

namespace fs = std::filesystem;

namespace {

const std::string kData = "synth:seed=3,scenes=8";

fs::path fresh_dir(const std::string& name) {
  fs::path d = fs::temp_directory_path() / ("vigt_test_dist_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

// Why not: the build has no MPI, or mpirun is not on this machine.
std::string skip_reason() {
  const std::string mpiexec = VIGT_MPIEXEC;
  if (mpiexec.empty()) return "this build has no MPI (install libopenmpi-dev and reconfigure)";
  if (::access(mpiexec.c_str(), X_OK) != 0) return mpiexec + " is not installed (apt-get install openmpi-bin)";
  return "";
}

// The environment of the ranks. In the sanitizer build, LeakSanitizer stays off for them: Open MPI
// keeps its runtime's allocations until exit by design and unloads its components (dlclose) in
// MPI_Finalize, so those reports cannot even be told apart by library for a suppression file.
// vigt-train's own leaks are checked by tests/train, which runs it without MPI; the address and UB
// checks stay on here.
const std::string kRankEnv = "ASAN_OPTIONS=\"${ASAN_OPTIONS}:detect_leaks=0\" timeout 300 ";

// mpirun as the CI machine needs it: root allowed, more ranks than cores allowed, no core binding
// (each rank's threads may use any core).
std::string mpirun(int ranks) {
  return kRankEnv + std::string(VIGT_MPIEXEC) + " --oversubscribe --allow-run-as-root --bind-to none -np " + std::to_string(ranks) + " ";
}

int exit_code(int status) { return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status); }

// Runs a shell command with stdout+stderr into `log`; returns its exit code.
int sh(const std::string& cmd, const fs::path& log) { return exit_code(std::system((cmd + " > " + log.string() + " 2>&1").c_str())); }

std::string read_all(const fs::path& p) {
  std::ifstream in(p);
  return std::string((std::istreambuf_iterator<char>(in)), {});
}

// micro with few queries (fast), validation every 5 steps (so the sharded validation runs too).
fs::path small_config(const fs::path& dir, double lr = 0.002) {
  nlohmann::json cfg;
  std::ifstream(std::string(VIGT_CONFIGS_DIR) + "/micro.json") >> cfg;
  cfg["train"]["positives"] = 64;
  cfg["train"]["negatives"] = 64;
  cfg["train"]["val_every"] = 5;
  cfg["train"]["val_samples"] = 2;
  cfg["train"]["lr"] = lr;
  const fs::path p = dir / ("micro_small_lr" + std::to_string(lr) + ".json");
  std::ofstream(p) << cfg.dump(2);
  return p;
}

std::string train_args(const fs::path& config, const fs::path& out, int steps, int batch) {
  return std::string(VIGT_TRAIN_BIN) + " --quiet --config " + config.string() + " --data " + kData + " --seed 5 --steps " +
         std::to_string(steps) + " --batch-size " + std::to_string(batch) + " --threads 1 --out " + out.string();
}

struct Row {
  double loss, grad_norm, val_loss;
};
std::vector<Row> metrics(const fs::path& dir) {
  std::ifstream in(dir / "metrics.jsonl");
  std::vector<Row> out;
  std::string line;
  int64_t expect = 0;
  while (std::getline(in, line)) {
    auto j = nlohmann::json::parse(line);
    REQUIRE(j.at("step").get<int64_t>() == expect++);  // one writer: each step once, in order
    out.push_back({j.at("loss").get<double>(), j.at("grad_norm").get<double>(), j.value("val_loss", NAN)});
  }
  return out;
}

double rel(double a, double b) { return std::abs(a - b) / std::max(std::abs(a), 1e-30); }

// Relative L2 distance between the two checkpoints' weights, per tensor (the worst) and overall.
struct WeightDiff {
  double worst_tensor = 0, overall = 0;
  std::string worst_name;
};
WeightDiff weight_diff(const fs::path& a, const fs::path& b) {
  auto fa = vigt::SafetensorsFile::open(a.string()), fb = vigt::SafetensorsFile::open(b.string());
  WeightDiff d;
  double diff2 = 0, norm2 = 0;
  for (const std::string& name : fa.names()) {
    if (name.rfind("model/", 0) != 0) continue;
    const vigt::Tensor ta = fa.get(name), tb = fb.get(name);
    REQUIRE(ta.numel() == tb.numel());
    const float* pa = ta.data<float>();
    const float* pb = tb.data<float>();
    double t_diff2 = 0, t_norm2 = 0;
    for (int64_t i = 0; i < ta.numel(); ++i) {
      t_diff2 += (double(pa[i]) - pb[i]) * (double(pa[i]) - pb[i]);
      t_norm2 += double(pa[i]) * pa[i];
    }
    diff2 += t_diff2;
    norm2 += t_norm2;
    const double r = t_norm2 > 0 ? std::sqrt(t_diff2 / t_norm2) : std::sqrt(t_diff2);
    if (r > d.worst_tensor) {
      d.worst_tensor = r;
      d.worst_name = name;
    }
  }
  d.overall = std::sqrt(diff2 / norm2);
  return d;
}

// The tolerance. The two runs compute the same global-batch mean gradient from the same samples
// (the loader gives rank r the keys s*2b + r*b + i that one process at 2b reads as slots r*b + i)
// and apply the same clipping and AdamW arithmetic to it; only the order of f32 additions differs:
// where one process sums a weight's gradient over all 2b samples inside one GEMM / reduction (and
// the loss over 2b*N queries), each rank sums b of them and the all-reduce adds the two partial sums;
// the division by 2 is exact, and the forward of each sample is the same computation in both runs.
// A reordered f32 sum differs by a few 2^-24 ~ 6e-8 relative to the sum of the magnitudes of its
// terms. For the losses, gradient norms and the weights as a whole (relative L2 distance) that is
// the relative error too: measured ~4e-8 for losses and weights, ~2e-7 for gradient norms, so 1e-6
// holds with margin and any real difference (other samples: ~1e-2; a sum not divided by the rank
// count: a gradient norm 2x) is far outside it.
constexpr double kTolerance = 1e-6;
// Single tensors are a different matter: where an element's gradient is a sum that nearly cancels
// (small compared with its terms), the same absolute rounding is a large relative error, and AdamW
// divides by sqrt(v), so it moves such an element by ~lr whatever the gradient's size. The extreme
// is the key part of attention's in_proj_bias, whose exact gradient is zero (softmax ignores a
// shift common to all keys): its "gradient" is pure rounding noise, and its ~1e-6 moves differ
// between any two summation orders. The worst tensor measured (such a bias) is 3e-5 relative:
// bounded here by 3e-4 (10x), which still catches a wrong shard or update in any one tensor (~1).
constexpr double kTensorTolerance = 3e-4;

}  // namespace

TEST_CASE("distributed/2 ranks at batch 1 equal 1 process at batch 2 (5 steps, losses and weights)") {
  if (const std::string why = skip_reason(); !why.empty()) {
    MESSAGE("skipped: " << why);
    return;
  }
  const fs::path d = fresh_dir("equiv");
  const fs::path cfg = small_config(d);
  const fs::path one = d / "one", two = d / "two";
  const auto t0 = std::chrono::steady_clock::now();
  REQUIRE(sh(train_args(cfg, one, 5, 2), d / "one.log") == 0);
  const auto t1 = std::chrono::steady_clock::now();
  const int rc = sh(mpirun(2) + train_args(cfg, two, 5, 1) + " --bucket-mb 0.25", d / "two.log");
  const auto t2 = std::chrono::steady_clock::now();
  const std::string log = read_all(d / "two.log");
  INFO(log);
  REQUIRE(rc == 0);
  MESSAGE("1 process: " << std::chrono::duration<double>(t1 - t0).count() << " s, 2 ranks: " << std::chrono::duration<double>(t2 - t1).count()
                        << " s");
  // Rank 0 says how it ran, and prints every rank's timing.
  CHECK(log.find("data parallel: mpi, 2 ranks, global batch 2 (1 per rank)") != std::string::npos);
  CHECK(log.find("per-rank time over 5 steps") != std::string::npos);

  const auto a = metrics(one), b = metrics(two);
  REQUIRE(a.size() == 5);
  REQUIRE(b.size() == 5);
  double worst_loss = 0, worst_norm = 0;
  for (size_t s = 0; s < a.size(); ++s) {
    worst_loss = std::max(worst_loss, rel(a[s].loss, b[s].loss));
    worst_norm = std::max(worst_norm, rel(a[s].grad_norm, b[s].grad_norm));
  }
  REQUIRE(!std::isnan(a[4].val_loss));
  const double val = rel(a[4].val_loss, b[4].val_loss);
  const WeightDiff w = weight_diff(vigt::apps::checkpoint_path(one, 5), vigt::apps::checkpoint_path(two, 5));
  MESSAGE("worst relative difference: loss " << worst_loss << ", grad norm " << worst_norm << ", val loss " << val << ", weights (L2) "
                                             << w.overall << " overall, " << w.worst_tensor << " worst tensor (" << w.worst_name << ")");
  CHECK(worst_loss < kTolerance);
  CHECK(worst_norm < kTolerance);
  CHECK(val < kTolerance);
  CHECK(w.overall < kTolerance);
  CHECK(w.worst_tensor < kTensorTolerance);
  // They are not trivially equal because nothing ran: the weights moved from their initialisation.
  CHECK(a[0].loss != a[4].loss);
  // Only rank 0 wrote the run folder (one summary, with every rank's timing).
  const auto summary = nlohmann::json::parse(read_all(two / "summary.json"));
  CHECK(summary.at("ranks").size() == 2);
  CHECK(summary.at("global_batch").get<int>() == 2);
  // The all-reduce overlapped the backward: with 10 buckets of 0.25 MiB, the hook started buckets
  // before the backward ended (all 10 of each step, unless a parameter was never reached).
  for (const auto& r : summary.at("ranks")) {
    MESSAGE("rank " << r.at("rank") << ": " << r.at("buckets_overlapped") << " of " << r.at("buckets") << " buckets started during the backward");
    CHECK(r.at("buckets").get<int>() == 5 * 10);
    CHECK(r.at("buckets_overlapped").get<int>() >= 5 * 9);
  }
  fs::remove_all(d);
}

// One rank under mpirun takes the whole data-parallel path (gradients packed into the buckets, the
// all-reduce, the mean written back, the ranks' agreement checks) with the all-reduce the identity
// and no division: the same arithmetic as a plain process, so the same bits. Any slip in the
// buckets' offsets or flags (a gradient written to another parameter, a missing one) shows here.
TEST_CASE("distributed/1 rank under mpirun runs the gradient reducer and trains bit for bit as a plain process") {
  if (const std::string why = skip_reason(); !why.empty()) {
    MESSAGE("skipped: " << why);
    return;
  }
  const fs::path d = fresh_dir("one_rank");
  const fs::path cfg = small_config(d);
  const fs::path plain = d / "plain", ranked = d / "ranked";
  REQUIRE(sh(train_args(cfg, plain, 4, 1), d / "plain.log") == 0);
  const int rc = sh(mpirun(1) + train_args(cfg, ranked, 4, 1) + " --bucket-mb 0.25", d / "ranked.log");
  const std::string log = read_all(d / "ranked.log");
  INFO(log);
  REQUIRE(rc == 0);
  CHECK(log.find("data parallel: mpi, 1 rank, global batch 1 (1 per rank)") != std::string::npos);
  const auto a = metrics(plain), b = metrics(ranked);
  REQUIRE(a.size() == 4);
  REQUIRE(b.size() == 4);
  for (size_t s = 0; s < a.size(); ++s) {
    CHECK(a[s].loss == b[s].loss);
    CHECK(a[s].grad_norm == b[s].grad_norm);
  }
  const WeightDiff w = weight_diff(vigt::apps::checkpoint_path(plain, 4), vigt::apps::checkpoint_path(ranked, 4));
  CHECK(w.overall == 0.0);
  CHECK(a[0].loss != a[3].loss);
}

TEST_CASE("distributed/a 2-rank run resumes on 1 process (same global batch) and ends where 1 process would") {
  if (const std::string why = skip_reason(); !why.empty()) {
    MESSAGE("skipped: " << why);
    return;
  }
  const fs::path d = fresh_dir("resume");
  const fs::path cfg = small_config(d);
  const fs::path one = d / "one", parts = d / "parts";
  REQUIRE(sh(train_args(cfg, one, 5, 2), d / "one.log") == 0);
  const int rc = sh(mpirun(2) + train_args(cfg, parts, 5, 1) + " --stop-after 3", d / "parts.log");
  INFO(read_all(d / "parts.log"));
  REQUIRE(rc == 130);  // interrupted as agreed by both ranks, checkpoint at step 3
  REQUIRE(metrics(parts).size() == 3);
  REQUIRE(sh(std::string(VIGT_TRAIN_BIN) + " --quiet --resume " + parts.string() + " --steps 5 --batch-size 2 --threads 1", d / "resume.log") == 0);
  const auto a = metrics(one), b = metrics(parts);
  REQUIRE(b.size() == 5);
  for (size_t s = 0; s < a.size(); ++s) CHECK(rel(a[s].loss, b[s].loss) < kTolerance);
  const WeightDiff w = weight_diff(vigt::apps::checkpoint_path(one, 5), vigt::apps::checkpoint_path(parts, 5));
  MESSAGE("weights after 2 ranks (3 steps) + 1 process (2 steps) vs 1 process: relative L2 " << w.overall);
  CHECK(w.overall < kTolerance);
  CHECK(w.worst_tensor < kTensorTolerance);
  fs::remove_all(d);
}

TEST_CASE("distributed/ranks started with different configs stop with a clear error on every rank") {
  if (const std::string why = skip_reason(); !why.empty()) {
    MESSAGE("skipped: " << why);
    return;
  }
  const fs::path d = fresh_dir("mismatch");
  const fs::path cfg = small_config(d), other = small_config(d, 0.001);
  // MPMD launch: rank 1 gets a config with another learning rate.
  const std::string cmd = mpirun(1) + train_args(cfg, d / "run", 3, 1) + " : -np 1 " + train_args(other, d / "run", 3, 1);
  const int rc = sh(cmd, d / "log.txt");
  const std::string log = read_all(d / "log.txt");
  INFO(log);
  CHECK(rc != 0);
  CHECK(rc != 124);  // not the timeout's kill: it ended by itself
  CHECK(log.find("rank 0 of 2: error: the ranks were not started alike (every rank needs the same config, data, seed, arguments, "
                      "weights and resume checkpoint); rank 1 differs from rank 0 in: config") != std::string::npos);
  CHECK(log.find("rank 1 of 2: error: the ranks were not started alike") != std::string::npos);
  fs::remove_all(d);
}

TEST_CASE("distributed/a stuck rank ends the job at the collective timeout, with a message") {
  if (const std::string why = skip_reason(); !why.empty()) {
    MESSAGE("skipped: " << why);
    return;
  }
  const fs::path d = fresh_dir("hang");
  const fs::path cfg = small_config(d);
  const auto t0 = std::chrono::steady_clock::now();
  const int rc = sh(mpirun(2) + train_args(cfg, d / "run", 5, 1) + " --comm-timeout 10 --inject-fault 1:2:hang", d / "log.txt");
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const std::string log = read_all(d / "log.txt");
  INFO(log);
  CHECK(rc != 0);
  CHECK(rc != 124);  // ended by the trainer's watchdog, not by the test's 300 s guard
  CHECK(log.find("rank 1: --inject-fault: hanging before step 2") != std::string::npos);
  CHECK(log.find("rank 0 of 2: all_reduce_sum(f32): no progress for 10 s") != std::string::npos);
  MESSAGE("the job ended " << took << " s after its start");
  fs::remove_all(d);
}

TEST_CASE("distributed/a dead rank ends the job instead of hanging it") {
  if (const std::string why = skip_reason(); !why.empty()) {
    MESSAGE("skipped: " << why);
    return;
  }
  const fs::path d = fresh_dir("dead");
  const fs::path cfg = small_config(d);
  const int rc = sh(mpirun(2) + train_args(cfg, d / "run", 5, 1) + " --comm-timeout 20 --inject-fault 1:2:exit", d / "log.txt");
  const std::string log = read_all(d / "log.txt");
  INFO(log);
  CHECK(rc != 0);
  CHECK(rc != 124);
  CHECK(log.find("rank 1: --inject-fault: dying before step 2") != std::string::npos);
  fs::remove_all(d);
}

// vigt-train: train ViGT from LiDAR rays on this project's engine.
//
//   vigt-train --config configs/tiny.json --data synth:seed=1,scenes=64 --steps 1000 --seed 1 --out runs/tiny
//   vigt-train --resume runs/tiny            (continues exactly where the last checkpoint left off)
//
// The step reads straight down, as in llm.c: load the batch, forward + loss, zero the gradients,
// backward, optimizer step. Everything a step draws at random is a function of (seed, step), and
// the checkpoint holds the weights, the optimizer state and the step: an interrupted and resumed run
// repeats the uninterrupted one bit for bit on the CPU.
#include <omp.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "autograd/ops/ops.h"
#include "nn/optim.h"
#include "tensor/safetensors.h"
#include "vigt/apps/checkpoint.h"
#include "vigt/apps/dataset.h"
#include "vigt/apps/training.h"

namespace fs = std::filesystem;
using namespace vigt;
using namespace vigt::apps;

namespace {

std::atomic<bool> g_stop{false};
extern "C" void on_signal(int) { g_stop = true; }

std::string read_text(const fs::path& p) {
  std::ifstream in(p);
  if (!in) throw std::runtime_error(p.string() + ": cannot read");
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// Writes `text` to `path` atomically (temp + rename).
void write_text(const fs::path& path, const std::string& text) {
  const fs::path tmp = path.string() + ".tmp";
  {
    std::ofstream out(tmp, std::ios::trunc);
    out << text;
    if (!out) throw std::runtime_error(tmp.string() + ": write failed");
  }
  fs::rename(tmp, path);
}

// Keeps the metrics lines of steps before `step` (a resumed run rewrites what follows).
void truncate_metrics(const fs::path& path, int64_t step) {
  if (!fs::exists(path)) return;
  std::ifstream in(path);
  std::string line, kept;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    try {
      if (nlohmann::json::parse(line).value("step", int64_t(-1)) < step) kept += line + "\n";
    } catch (const std::exception&) {
      break;  // a line cut by a crash: everything after it is rewritten
    }
  }
  write_text(path, kept);
}

std::string format_eta(double seconds) {
  if (!std::isfinite(seconds) || seconds < 0) return "--:--";
  const long s = long(seconds);
  char buf[32];
  if (s >= 3600) std::snprintf(buf, sizeof buf, "%ld:%02ld:%02ld", s / 3600, (s / 60) % 60, s % 60);
  else std::snprintf(buf, sizeof buf, "%02ld:%02ld", s / 60, s % 60);
  return buf;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"vigt-train: train ViGT from LiDAR rays"};
  std::string config_path, data_spec, out_dir, resume_dir, init_weights;
  int64_t steps = -1, threads = 0, stop_after = -1;
  uint64_t seed = 0;
  bool quiet = false;
  app.add_option("--config", config_path, "model + training config (configs/tiny.json)");
  app.add_option("--data", data_spec, "synth:seed=S,scenes=N[,res=R] or a folder of nuScenes-style frames");
  app.add_option("--steps", steps, "optimizer steps (default: the config's train.steps)");
  app.add_option("--seed", seed, "seed of the initialisation and of every random draw");
  app.add_option("--out", out_dir, "run folder (config, metrics.jsonl, checkpoints, summary)");
  app.add_option("--resume", resume_dir, "continue the run in this folder from its last checkpoint");
  app.add_option("--init-weights", init_weights, "start from these weights (safetensors, official key names)");
  app.add_option("--threads", threads, "OpenMP threads (default: all cores)");
  app.add_flag("--quiet", quiet, "no progress bar");
  app.add_option("--stop-after", stop_after, "stop as if interrupted once this step is reached (checkpoint, exit 130)");
  CLI11_PARSE(app, argc, argv);

  try {
    if (threads > 0) omp_set_num_threads(int(threads));
    std::string model_json, train_json;
    int64_t start_step = 0;
    CheckpointMeta resumed;
    fs::path resume_from;
    if (!resume_dir.empty()) {
      if (out_dir.empty()) out_dir = resume_dir;
      auto ckpts = list_checkpoints(resume_dir);
      if (ckpts.empty()) throw std::runtime_error(resume_dir + ": no complete checkpoint to resume from");
      resume_from = ckpts.back();
      resumed = read_checkpoint_meta(resume_from);
      model_json = resumed.model_config_json;
      train_json = resumed.train_config_json;
      if (data_spec.empty()) data_spec = resumed.data_spec;
      seed = resumed.seed;
      start_step = resumed.step;
    } else {
      if (config_path.empty() || data_spec.empty() || out_dir.empty())
        throw std::runtime_error("need --config, --data and --out (or --resume DIR)");
      model_json = read_text(config_path);
      train_json = model_json;
    }
    const model::ViGTConfig mcfg = model::ViGTConfig::from_json_text(model_json, config_path.empty() ? resume_from.string() : config_path);
    TrainConfig tcfg = TrainConfig::from_json_text(train_json, config_path.empty() ? resume_from.string() : config_path);
    if (steps >= 0) tcfg.steps = steps;
    // The run's own record of its settings (steps included), reused verbatim on resume.
    nlohmann::json run_config = nlohmann::json::parse(model_json);
    run_config["train"] = nlohmann::json::parse(tcfg.to_json());
    const std::string run_config_text = run_config.dump(2);

    fs::create_directories(out_dir);
    const fs::path metrics_path = fs::path(out_dir) / "metrics.jsonl";
    write_text(fs::path(out_dir) / "config.json", run_config_text + "\n");

    // --- model, optimizer, schedule, data ---------------------------------------------------------
    model::ViGT model(mcfg, seed);
    model.freeze("model.encoder.cam_encoder.backbone.cls_token");   // unused by ViGT (official: frozen)
    model.freeze("model.encoder.cam_encoder.backbone.mask_token");
    if (!init_weights.empty() && resume_from.empty()) {
      std::map<std::string, Tensor> w;
      SafetensorsFile f = SafetensorsFile::open(init_weights);
      for (const auto& n : f.names()) w[n] = f.get(n);
      model.load_state_dict(w, init_weights);
    }
    nn::AdamW optimizer(nn::decay_groups(model, tcfg.weight_decay), {tcfg.lr, tcfg.beta1, tcfg.beta2, tcfg.eps});
    const int64_t warmup = int64_t(std::llround(tcfg.warmup_fraction * double(tcfg.steps)));
    const nn::WarmupCosine schedule{tcfg.lr, tcfg.min_lr, warmup, tcfg.steps};
    CheckpointMeta meta;
    meta.seed = seed;
    meta.data_spec = data_spec;
    meta.model_config_json = run_config_text;
    meta.train_config_json = run_config_text;
    if (!resume_from.empty()) {
      meta = load_checkpoint(resume_from, model, &optimizer);
      meta.model_config_json = meta.train_config_json = run_config_text;  // --steps may have grown
      std::fprintf(stderr, "resuming %s at step %lld\n", resume_from.string().c_str(), (long long)meta.step);
    }
    truncate_metrics(metrics_path, start_step);

    auto source = open_source(data_spec);
    const int64_t short_side = mcfg.image_short_side;
    BatchLoader loader(*source, short_side, tcfg, seed);
    const auto val = tcfg.val_every > 0 ? validation_samples(*source, short_side, tcfg, seed, tcfg.val_samples) : std::vector<TrainSample>{};
    const std::vector<Tensor> params = model.parameters(/*trainable_only=*/true);
    std::fprintf(stderr, "vigt-train: %s, %lld parameters, data %s (%lld scenes, families:", mcfg.name.c_str(),
                 (long long)model.num_parameters(true), data_spec.c_str(), (long long)source->size());
    for (const auto& f : loader.families()) std::fprintf(stderr, " %s", f.c_str());
    std::fprintf(stderr, "), %d threads, steps %lld..%lld\n", omp_get_max_threads(), (long long)start_step, (long long)tcfg.steps);

    std::signal(SIGINT, on_signal);
    std::signal(SIGTERM, on_signal);
    std::ofstream metrics(metrics_path, std::ios::app);
    const bool tty = isatty(2) && !quiet;
    const auto t_start = std::chrono::steady_clock::now();
    double last_loss = NAN;
    int64_t step = start_step;

    auto save = [&](int64_t next_step) {
      meta.step = next_step;
      meta.optimizer_steps = optimizer.steps_taken();
      save_checkpoint(checkpoint_path(out_dir, next_step), model, optimizer, meta);
      prune_checkpoints(out_dir, tcfg.keep_last);
    };

    // --- the loop ------------------------------------------------------------------------------------
    for (; step < tcfg.steps && !g_stop; ++step) {
      if (step == stop_after) {
        g_stop = true;
        break;
      }
      const auto t0 = std::chrono::steady_clock::now();
      Batch batch = loader.get(step);                                          // 1. load the batch
      const double lr = schedule.lr(step);
      optimizer.zero_grad();                                                   // 2. zero the gradients
      double loss_sum = 0;
      const int64_t micro = tcfg.batch_size;
      for (int64_t a = 0; a < tcfg.grad_accum; ++a) {
        Batch part;
        for (int64_t b = a * micro; b < (a + 1) * micro; ++b) part.cameras.push_back(batch.cameras[size_t(b)]);
        part.queries = narrow(batch.queries, 0, a * micro, micro);
        part.labels = narrow(batch.labels, 0, a * micro, micro);
        Tensor loss = forward_loss(model, part);                               // 3. forward + loss
        backward(tcfg.grad_accum > 1 ? loss / double(tcfg.grad_accum) : loss); // 4. backward
        loss_sum += loss.item();
      }
      const double loss_value = loss_sum / double(tcfg.grad_accum);
      const double grad_norm = tcfg.clip_grad_norm > 0 ? nn::clip_grad_norm(params, tcfg.clip_grad_norm) : nn::grad_norm(params);
      bool skipped = false;
      if (std::isfinite(loss_value) && std::isfinite(grad_norm)) {
        optimizer.step(lr);                                                    // 5. optimizer step
      } else {
        skipped = true;
        meta.bad_steps++;
        std::fprintf(stderr, "\nwarning: step %lld: non-finite %s (loss %g, grad norm %g): step skipped (%lld of %lld allowed)\n",
                     (long long)step, std::isfinite(loss_value) ? "gradient" : "loss", loss_value, grad_norm,
                     (long long)meta.bad_steps, (long long)tcfg.max_bad_steps);
        if (meta.bad_steps > tcfg.max_bad_steps)
          throw std::runtime_error("stopping: " + std::to_string(meta.bad_steps) + " non-finite steps (train.max_bad_steps = " +
                                   std::to_string(tcfg.max_bad_steps) + "); lower the learning rate or check the data");
      }
      const double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      const double samples_per_s = double(tcfg.batch_size * tcfg.grad_accum) / dt;
      const double gflops = step_flops(mcfg, batch) / dt / 1e9;
      last_loss = loss_value;

      nlohmann::json m = {{"step", step}, {"loss", loss_value}, {"lr", lr}, {"grad_norm", grad_norm}, {"time_s", dt},
                          {"samples_per_s", samples_per_s}, {"gflops", gflops}, {"mfu", gflops / tcfg.peak_gflops}, {"skipped", skipped}};
      const bool validate = tcfg.val_every > 0 && !val.empty() && ((step + 1) % tcfg.val_every == 0 || step + 1 == tcfg.steps);
      if (validate) {
        const double v = validation_loss(model, val);
        m["val_loss"] = v;
        if (v < meta.best_val_loss) {
          meta.best_val_loss = v;
          meta.step = step + 1;
          meta.optimizer_steps = optimizer.steps_taken();
          save_checkpoint(fs::path(out_dir) / "best.safetensors", model, optimizer, meta);
        }
      }
      metrics << m.dump() << "\n";
      metrics.flush();

      const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
      const double eta = elapsed / double(step + 1 - start_step) * double(tcfg.steps - step - 1);
      if (tty || !quiet) {
        const int width = 24, filled = int(double(width) * double(step + 1) / double(std::max<int64_t>(1, tcfg.steps)));
        std::string bar(size_t(filled), '#');
        bar.resize(size_t(width), '.');
        char line[256];
        std::snprintf(line, sizeof line, "[%s] step %lld/%lld  loss %.4f  |g| %.3f  lr %.2e  %.2f samples/s  %.1f GFLOP/s (MFU %.1f%%)  ETA %s",
                      bar.c_str(), (long long)step + 1, (long long)tcfg.steps, loss_value, grad_norm, lr, samples_per_s, gflops,
                      100 * gflops / tcfg.peak_gflops, format_eta(eta).c_str());
        if (tty) std::fprintf(stderr, "\r%s", line);
        else if ((step + 1) % 10 == 0 || step + 1 == tcfg.steps || step == start_step) std::fprintf(stderr, "%s\n", line);
        if (validate) std::fprintf(stderr, "%sval loss %.4f (best %.4f)\n", tty ? "\n" : "", m["val_loss"].get<double>(), meta.best_val_loss);
      }
      if (tcfg.checkpoint_every > 0 && (step + 1) % tcfg.checkpoint_every == 0) save(step + 1);
    }
    if (tty) std::fprintf(stderr, "\n");
    save(step);
    const double total = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
    nlohmann::json summary = {{"steps", step}, {"final_loss", last_loss}, {"best_val_loss", meta.best_val_loss < 1e299 ? nlohmann::json(meta.best_val_loss) : nlohmann::json(nullptr)},
                              {"seconds", total}, {"bad_steps", meta.bad_steps}, {"interrupted", bool(g_stop)},
                              {"parameters", model.num_parameters(true)}, {"data", data_spec}, {"seed", seed}};
    write_text(fs::path(out_dir) / "summary.json", summary.dump(2) + "\n");
    if (g_stop) {
      std::fprintf(stderr, "interrupted: saved %s; continue with --resume %s\n", checkpoint_path(out_dir, step).string().c_str(), out_dir.c_str());
      return 130;
    }
    std::fprintf(stderr, "done: %lld steps in %.1f s; results in %s (metrics.jsonl, summary.json, checkpoints)\n", (long long)step, total, out_dir.c_str());
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "\nvigt-train: error: %s\n", e.what());
    return 1;
  }
}

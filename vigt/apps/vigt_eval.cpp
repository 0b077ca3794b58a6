// vigt-eval: score a trained ViGT with the paper's metrics (docs/evaluation.md).
//
//   vigt-eval --weights CKPT --data DIR|synth:seed=S,scenes=N --json OUT.json [--config C]
//             [--split val,heldout] [--rays 2048] [--depth normalized|eq3|exit] [--drop-cameras 1,3]
//
// Prints Table 2 (AbsRel, CD per rig family) and Table 1 (F1, IoU inside mask_camera) and writes
// the same numbers as JSON: {"absrel": {"overall": x, "<family>": y}, "chamfer", "f1", "iou",
// "f1_nonground", ...}; with --drop-cameras a "drop_cameras": {"<k>": {...}} section repeats them
// with k non-front cameras removed.
#include <omp.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>

#include "autograd/grad_mode.h"
#include "kernels/cuda/runtime.h"
#include "vigt/apps/evaluation.h"
#include "vigt/apps/precision.h"
#include "vigt/eval/model_field.h"

using namespace vigt;

int main(int argc, char** argv) {
  CLI::App app{"vigt-eval: AbsRel / Chamfer along LiDAR rays and F1 / IoU of binary voxels"};
  std::string weights, data_spec, json_path, config_path, splits = "val,heldout", depth = "normalized", drop, device_arg = "cpu";
  int64_t rays = 2048, threads = 0, max_frames = 0, chunk = 65536;
  double stop = 1e-4;
  bool plain = false, no_voxels = false, per_frame = false, zero_images = false;
  app.add_option("--weights", weights, "checkpoint (ckpt-*.safetensors, a folder of them, or official-key weights)")->required();
  app.add_option("--data", data_spec, "a folder of frames (vigt-synth output) or synth:seed=S,scenes=N[,res=R][,family=F][,images=rgb|depth]")->required();
  app.add_option("--json", json_path, "write the metrics here");
  app.add_option("--config", config_path, "model config (default: the checkpoint's model_config metadata)");
  app.add_option("--split", splits, "splits to score, comma-separated ('all' for every frame)");
  app.add_option("--rays", rays, "LiDAR rays per frame (evenly spaced; 0 = all)");
  app.add_option("--depth", depth, "depth formula: normalized (release), eq3 (paper), exit (background at exit)");
  app.add_option("--stop", stop, "early termination at transmittance below this (0 = off)");
  app.add_option("--chunk", chunk, "decoder queries per batch");
  app.add_option("--max-frames", max_frames, "score at most this many frames (0 = all)");
  app.add_option("--drop-cameras", drop, "repeat with k non-front cameras removed, e.g. 1,3");
  app.add_option("--threads", threads, "OpenMP threads");
  app.add_option("--device", device_arg, "where the network runs: cpu or cuda (rendering and metrics stay on the CPU)")
      ->check(CLI::IsMember({"cpu", "cuda"}));
  apps::PrecisionFlags precision;
  apps::add_precision_flags(app, precision);
  app.add_flag("--plain", plain, "decode through ViGT::decode instead of the folded fast path");
  app.add_flag("--no-voxels", no_voxels, "skip the voxel metrics");
  app.add_flag("--per-frame", per_frame, "include per-frame rows in the JSON");
  app.add_flag("--zero-images", zero_images, "feed zero images, as the image-blind control (train.zero_images) was trained");
  CLI11_PARSE(app, argc, argv);
  try {
    if (threads > 0) omp_set_num_threads(int(threads));
    auto model = apps::load_model(weights, config_path);
    const Device device = device_arg == "cuda" ? Device::cuda : Device::cpu;
    if (device == Device::cuda) cuda::init();  // throws, saying why, without a GPU or without CUDA in this build
    apps::apply_precision_flags(precision, device);
    model->to(device);
    NoGradGuard no_grad;
    apps::EvalSource source(data_spec);
    std::vector<int64_t> idx = source.indices(splits);
    if (max_frames > 0 && int64_t(idx.size()) > max_frames) idx.resize(size_t(max_frames));
    apps::EvalOptions opt;
    opt.max_rays = rays;
    opt.rays.mode = eval::parse_depth_mode(depth);
    opt.rays.stop_transmittance = stop;
    opt.rays.chunk = opt.voxels.chunk = chunk;
    opt.rays.roi.min = opt.voxels.grid.origin = model->config.roi_min;
    opt.rays.roi.max = model->config.roi_max;
    opt.voxels_enabled = !no_voxels;
    std::vector<int64_t> drops = {0};
    if (!drop.empty()) {
      std::stringstream ss(drop);
      for (std::string s; std::getline(ss, s, ',');) drops.push_back(std::stoll(s));
    }
    std::vector<apps::EvalReport> reports(drops.size());
    for (size_t f = 0; f < idx.size(); ++f) {
      std::optional<data::Occ3DLabels> gt;
      const data::Frame frame = source.frame(idx[f], &gt);
      const apps::SampleInfo info = source.info(idx[f]);
      for (size_t d = 0; d < drops.size(); ++d) {
        const int64_t non_front = int64_t(frame.cameras.size()) - (frame.front_camera_idx >= 0 ? 1 : 0);
        if (drops[d] > non_front) continue;
        model::CameraSet cams = apps::frame_cameras(frame, model->config.image_short_side, drops[d]);
        if (zero_images)
          for (Tensor& im : cams.images) im = zeros(im.shape());
        cams = cams.to(device);
        Tensor bev = model->encode({cams});
        eval::LogitField field = plain ? eval::model_field(*model, bev)
                                       : eval::folded_field(std::make_shared<eval::FoldedDecoder>(*model->decoder, bev));
        apps::FrameMetrics m = apps::evaluate_frame(field, frame, info, gt ? &*gt : nullptr, opt);
        reports[d].add(m);
        std::fprintf(stderr, "[%zu/%zu] %s (%s)%s: AbsRel %.4f CD %.3f F1 %.4f IoU %.4f  %.1fs\n", f + 1, idx.size(), info.name.c_str(),
                     info.family.c_str(), drops[d] ? (" drop " + std::to_string(drops[d])).c_str() : "", m.absrel, m.chamfer.chamfer,
                     m.has_voxels ? m.voxels.f1() : NAN, m.has_voxels ? m.voxels.iou() : NAN, m.seconds);
      }
    }
    std::printf("%s", apps::format_tables(reports[0], "ViGT").c_str());
    nlohmann::json j = nlohmann::json::parse(apps::report_json(reports[0], per_frame));
    for (size_t d = 1; d < drops.size(); ++d) {
      std::printf("\n--- %lld non-front camera(s) dropped ---\n%s", (long long)drops[d], apps::format_tables(reports[d], "ViGT").c_str());
      j["drop_cameras"][std::to_string(drops[d])] = nlohmann::json::parse(apps::report_json(reports[d], per_frame));
    }
    j["settings"] = {{"weights", weights}, {"data", data_spec}, {"split", splits}, {"rays_per_frame", rays}, {"zero_images", zero_images}, {"depth", depth},
                     {"stop_transmittance", stop}, {"step", opt.rays.step}, {"voxel_points", opt.voxels.points_per_voxel},
                     {"threshold", opt.voxels.threshold}, {"path", plain ? "plain" : "folded"}};
    if (!json_path.empty()) {
      std::ofstream out(json_path);
      if (!out) throw std::runtime_error(json_path + ": cannot write");
      out << j.dump(2) << "\n";
    }
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "vigt-eval: error: %s\n", e.what());
    return 1;
  }
}

// vigt-infer: run a trained ViGT on one frame.
//
//   vigt-infer --config configs/paper.json --summary                   parameters per module, FLOPs
//   vigt-infer --config C --weights W.safetensors --frame DIR --points pts.csv --out occ.csv
//   vigt-infer --config C --weights W --frame DIR --bev-out bev.safetensors --grid-out grid.safetensors
//   vigt-infer ... --device cuda                                       the network on the GPU
//
// --points: a CSV of ego-frame x,y,z per line; --out gets x,y,z,probability. --grid-out stores the
// occupancy probability at the centres of the Occ3D grid (200 x 200 x 16 voxels of 0.4 m over the ROI).
#include <omp.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <fstream>
#include <sstream>

#include "autograd/ops/ops.h"
#include "data/frame.h"
#include "data/preprocess.h"
#include "kernels/cuda/runtime.h"
#include "tensor/safetensors.h"
#include "vigt/apps/evaluation.h"
#include "vigt/apps/precision.h"
#include "vigt/summary.h"
#include "vigt/vigt_model.h"

using namespace vigt;

namespace {
Tensor read_points_csv(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path + ": cannot open the points file");
  std::vector<double> v;
  std::string line;
  int64_t n = 0, lineno = 0;
  while (std::getline(in, line)) {
    ++lineno;
    if (line.empty() || line[0] == '#') continue;
    std::replace(line.begin(), line.end(), ',', ' ');
    std::istringstream ss(line);
    double x, y, z;
    if (!(ss >> x >> y >> z)) throw std::runtime_error(path + ":" + std::to_string(lineno) + ": expected x,y,z");
    if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z)) throw std::runtime_error(path + ":" + std::to_string(lineno) + ": non-finite coordinate");
    v.insert(v.end(), {x, y, z});
    ++n;
  }
  if (n == 0) throw std::runtime_error(path + ": no points");
  return from_vector(v, {1, n, 3});
}
}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"vigt-infer: BEV features and occupancy for one frame"};
  std::string config_path, weights, frame_dir, points_path, out_path, bev_out, grid_out, device_arg = "cpu";
  bool summary = false;
  int64_t threads = 0, chunk = 131072;
  app.add_option("--config", config_path, "model config")->required();
  app.add_flag("--summary", summary, "print parameters per module and forward FLOPs, then exit");
  app.add_option("--weights", weights, "model weights (safetensors; official key names, or a vigt-train checkpoint)");
  app.add_option("--frame", frame_dir, "a frame in the nuScenes-style layout");
  app.add_option("--points", points_path, "CSV of ego-frame query points x,y,z");
  app.add_option("--out", out_path, "CSV of x,y,z,probability");
  app.add_option("--bev-out", bev_out, "save the BEV feature map [F, H, W] (safetensors)");
  app.add_option("--grid-out", grid_out, "save occupancy at the 200x200x16 Occ3D voxel centres (safetensors)");
  app.add_option("--threads", threads, "OpenMP threads");
  app.add_option("--device", device_arg, "where the network runs: cpu or cuda (frame decoding and file output stay on the CPU)")
      ->check(CLI::IsMember({"cpu", "cuda"}));
  apps::PrecisionFlags precision;
  apps::add_precision_flags(app, precision);
  app.add_option("--chunk", chunk, "query points decoded at once");
  CLI11_PARSE(app, argc, argv);
  try {
    if (threads > 0) omp_set_num_threads(int(threads));
    const model::ViGTConfig cfg = model::ViGTConfig::from_file(config_path);
    if (summary) {
      model::ViGT m(cfg, 0);
      // 6 cameras of the demo's 1600 x 900 after Resize(short side), floored to the patch size.
      const int64_t h = cfg.image_short_side, w = cfg.image_short_side * 1600 / 900;
      std::printf("%s", model::summary_text(m, 6, h, w, 300000).c_str());
      return 0;
    }
    if (weights.empty() || frame_dir.empty()) throw std::runtime_error("need --weights and --frame (or --summary)");
    std::unique_ptr<model::ViGT> loaded = apps::load_model(weights, config_path);  // official names or a vigt-train checkpoint
    model::ViGT& m = *loaded;
    m.eval();
    const Device device = device_arg == "cuda" ? Device::cuda : Device::cpu;
    if (device == Device::cuda) cuda::init();  // throws, saying why, without a GPU or without CUDA in this build
    apps::apply_precision_flags(precision, device);
    m.to(device);
    NoGradGuard no_grad;
    data::Frame frame = data::load_frame(frame_dir);
    model::CameraSet cams = apps::frame_cameras(frame, cfg.image_short_side);
    cams = cams.to(device);
    Tensor bev = m.encode({cams});                                        // [1, F, H, W]
    if (!bev_out.empty()) save_safetensors(bev_out, {{"bev", select(bev, 0, 0)}});
    auto occupancy = [&](const Tensor& q) {                              // [1, N, 3] on the host -> [N] on the host
      const Tensor qd = on_device(q, device);
      std::vector<Tensor> parts;
      for (int64_t s = 0; s < q.size(1); s += chunk) parts.push_back(select(m.occupancy(bev, narrow(qd, 1, s, std::min(chunk, q.size(1) - s))), 0, 0));
      return on_device(concat(parts, 0), Device::cpu);
    };
    if (!points_path.empty()) {
      Tensor q = read_points_csv(points_path);
      Tensor p = occupancy(q);
      std::FILE* out = out_path.empty() ? stdout : std::fopen(out_path.c_str(), "w");
      if (!out) throw std::runtime_error(out_path + ": cannot write");
      const float* qp = q.data<float>();
      const auto pv = to_vector(p);
      for (int64_t i = 0; i < q.size(1); ++i) std::fprintf(out, "%.4f,%.4f,%.4f,%.6f\n", qp[3 * i], qp[3 * i + 1], qp[3 * i + 2], pv[size_t(i)]);
      if (out != stdout) std::fclose(out);
    }
    if (!grid_out.empty()) {
      const int64_t X = 200, Y = 200, Z = 16;
      std::vector<double> centres;
      centres.reserve(size_t(X * Y * Z * 3));
      for (int64_t i = 0; i < X; ++i)
        for (int64_t j = 0; j < Y; ++j)
          for (int64_t k = 0; k < Z; ++k) centres.insert(centres.end(), {-40 + 0.4 * (double(i) + 0.5), -40 + 0.4 * (double(j) + 0.5), -1 + 0.4 * (double(k) + 0.5)});
      Tensor p = occupancy(from_vector(centres, {1, X * Y * Z, 3}));
      save_safetensors(grid_out, {{"occupancy", reshape(p, {X, Y, Z})}});
    }
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "vigt-infer: error: %s\n", e.what());
    return 1;
  }
}

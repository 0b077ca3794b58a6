// vigt-render: what a trained ViGT sees, as files (docs/evaluation.md).
//
//   vigt-render --weights CKPT --data DIR|synth:... --out DIR [--config C] [--frames 1] [--index I]
//
// Per frame, into OUT/<scene>/: rendered.ply and lidar.ply (LiDAR-ray points, height-coloured),
// depth.png (rendered range per scored ray on a range image: rows = elevation order, turbo),
// bev.png (the BEV feature map: mean over channels, turbo),
// voxels_bev.png (height of the highest predicted voxel per column), occupancy.png (the release's
// height-coloured render from a virtual camera, eye (-4, 0, 10) looking at (12, 0, 0), fov 90),
// occupancy_slice.png (probability at z = 0.2 m over the ROI), attention_cam<c>.png (camera to BEV)
// and attention_bev_to_cam<c>.png (BEV centre query to camera patches), labels.npz (predicted
// voxels, Occ3D layout; needs ground-truth masks or scores the whole grid).
#include <omp.h>

#include <CLI/CLI.hpp>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "autograd/grad_mode.h"
#include "autograd/ops/ops.h"
#include "vigt/apps/evaluation.h"
#include "vigt/eval/attention.h"
#include "vigt/eval/model_field.h"
#include "vigt/eval/outputs.h"

using namespace vigt;
namespace fs = std::filesystem;

int main(int argc, char** argv) {
  CLI::App app{"vigt-render: point clouds (PLY), depth / BEV / occupancy / attention images (PNG), predicted labels.npz"};
  std::string weights, data_spec, out_dir, config_path, splits = "val,heldout";
  int64_t frames = 1, threads = 0, rays = 8192, image = 512;
  app.add_option("--weights", weights, "checkpoint")->required();
  app.add_option("--data", data_spec, "a folder of frames or synth:seed=S,scenes=N[,res=R][,family=F][,images=rgb|depth]")->required();
  app.add_option("--out", out_dir, "output folder")->required();
  app.add_option("--config", config_path, "model config (default: the checkpoint's metadata)");
  app.add_option("--split", splits, "splits to take frames from");
  app.add_option("--frames", frames, "how many frames");
  app.add_option("--rays", rays, "LiDAR rays rendered per frame (0 = all)");
  app.add_option("--image", image, "occupancy render size (pixels per side)");
  app.add_option("--threads", threads, "OpenMP threads");
  CLI11_PARSE(app, argc, argv);
  try {
    if (threads > 0) omp_set_num_threads(int(threads));
    auto model = apps::load_model(weights, config_path);
    NoGradGuard no_grad;
    apps::EvalSource source(data_spec);
    std::vector<int64_t> idx = source.indices(splits);
    if (int64_t(idx.size()) > frames) idx.resize(size_t(std::max<int64_t>(frames, 0)));
    for (int64_t i : idx) {
      std::optional<data::Occ3DLabels> gt;
      const data::Frame frame = source.frame(i, &gt);
      const apps::SampleInfo info = source.info(i);
      const fs::path dir = fs::path(out_dir) / info.name;
      fs::create_directories(dir);
      model::CameraSet cams = apps::frame_cameras(frame, model->config.image_short_side);
      model::EncodeTrace trace;
      Tensor bev = model->encode({cams}, &trace);
      auto folded = std::make_shared<eval::FoldedDecoder>(*model->decoder, bev);
      eval::LogitField field = eval::folded_field(folded);
      apps::EvalOptions opt;
      opt.max_rays = rays;
      opt.rays.roi.min = opt.voxels.grid.origin = model->config.roi_min;
      opt.rays.roi.max = model->config.roi_max;
      apps::FrameOutputs outs;
      apps::FrameMetrics m = apps::evaluate_frame(field, frame, info, gt ? &*gt : nullptr, opt, &outs);
      eval::write_ply(dir / "rendered.ply", outs.rendered_points.data(), m.rays);
      eval::write_ply(dir / "lidar.ply", outs.gt_points.data(), m.rays);
      {  // depth: rendered vs GT range side by side, one column per ray (rays in sweep order), 0..60 m
        const int64_t w = std::max<int64_t>(1, int64_t(std::ceil(std::sqrt(double(m.rays))))), h = std::max<int64_t>(1, (m.rays + w - 1) / w);
        std::vector<float> img(size_t(2 * w * h), NAN);
        for (int64_t r = 0; r < m.rays; ++r) {
          img[size_t((r / w) * 2 * w + r % w)] = outs.rendered_depth[size_t(r)];
          img[size_t((r / w) * 2 * w + w + r % w)] = outs.gt_range[size_t(r)];
        }
        eval::write_png(dir / "depth.png", eval::colourize(img, 0.0, 60.0), 2 * w, h);
      }
      {  // BEV feature map: mean over channels, rows = x (forward up), cols = y (left on the left)
        Tensor b = contiguous(select(bev, 0, 0));
        const int64_t F = b.size(0), H = b.size(1), W = b.size(2);
        std::vector<float> img(size_t(H * W), 0.0f);
        const float* p = b.data<float>();
        for (int64_t c = 0; c < F; ++c)
          for (int64_t r = 0; r < H; ++r)
            for (int64_t q = 0; q < W; ++q) img[size_t((H - 1 - r) * W + (W - 1 - q))] += p[(c * H + r) * W + q] / float(F);
        eval::write_png(dir / "bev.png", eval::colourize(img), W, H);
      }
      {  // occupancy probability on the horizontal plane z = 0.2 m, 0.4 m pixels
        const eval::VoxelGrid& g = opt.voxels.grid;
        std::vector<float> pts, logits(size_t(g.nx * g.ny)), img(size_t(g.nx * g.ny));
        for (int64_t a = 0; a < g.nx; ++a)
          for (int64_t b = 0; b < g.ny; ++b)
            pts.insert(pts.end(), {float(g.origin[0] + (double(a) + 0.5) * g.voxel), float(g.origin[1] + (double(b) + 0.5) * g.voxel), 0.2f});
        field(pts.data(), g.nx * g.ny, logits.data());
        for (int64_t a = 0; a < g.nx; ++a)
          for (int64_t b = 0; b < g.ny; ++b) img[size_t((g.nx - 1 - a) * g.ny + (g.ny - 1 - b))] = 1.0f / (1.0f + std::exp(-logits[size_t(a * g.ny + b)]));
        eval::write_png(dir / "occupancy_slice.png", eval::colourize(img, 0.0, 1.0), g.ny, g.nx);
      }
      if (!outs.predicted_voxels.empty()) {
        eval::write_png(dir / "voxels_bev.png", eval::voxel_bev_image(outs.predicted_voxels, 200, 200, 16), 200, 200);
        apps::write_predicted_labels((dir / "labels.npz").string(), outs.predicted_voxels, gt ? &*gt : nullptr);
      }
      {
        const auto cam = eval::PinholeCamera::look_at({-4, 0, 10}, {12, 0, 0}, 90.0, image, image);
        eval::Roi roi;
        roi.min = model->config.roi_min;
        roi.max = model->config.roi_max;
        eval::ImageResult r = eval::render_occupancy_image(field, cam, roi);
        eval::write_png(dir / "occupancy.png", eval::to_rgb8(r.rgb), r.width, r.height);
      }
      const eval::AttentionMaps att = eval::projector_attention(*model, cams, trace, int64_t(trace.kv.size()) - 1);
      const int64_t centre = (att.bev_h / 2) * att.bev_w + att.bev_w / 2;
      for (size_t c = 0; c < att.cameras.size(); ++c) {
        eval::write_png(dir / ("attention_cam" + std::to_string(c) + ".png"), eval::colourize(att.camera_to_bev(int64_t(c))), att.bev_w, att.bev_h);
        eval::write_png(dir / ("attention_bev_to_cam" + std::to_string(c) + ".png"), eval::colourize(att.bev_to_camera(centre, int64_t(c))),
                        att.cameras[c].grid_w, att.cameras[c].grid_h);
      }
      std::printf("%s: %lld rays, AbsRel %.4f, CD %.3f -> %s\n", info.name.c_str(), (long long)m.rays, m.absrel, m.chamfer.chamfer, dir.string().c_str());
      // Where the last projector's queries look, against the calibration (which the model never sees).
      std::vector<eval::AttentionMaps::CameraGeometry> geometry;
      for (size_t c = 0; c < cams.images.size(); ++c) {
        const data::CameraView& v = frame.cameras[c];
        const double sx = double(cams.images[c].size(2)) / double(v.width), sy = double(cams.images[c].size(1)) / double(v.height);
        eval::AttentionMaps::CameraGeometry g;
        const std::vector<double> k = to_vector(v.intrinsics), m = to_vector(v.ego_to_cam);
        for (int i = 0; i < 3; ++i)
          for (int j = 0; j < 3; ++j) g.k[size_t(3 * i + j)] = k[size_t(3 * i + j)] * (i == 0 ? sx : i == 1 ? sy : 1.0);
        std::copy(m.begin(), m.end(), g.ego_to_cam.begin());
        geometry.push_back(g);
      }
      const auto routing = att.geometric_routing(geometry, model->config.roi_min, model->config.roi_max, 0.5, model->config.backbone.patch_size);
      std::printf("  last projector's attention on each BEV cell's own patch columns: %.3f (uniform %.3f, %.2fx) over %lld cells\n",
                  routing.learned, routing.uniform, routing.uniform > 0 ? routing.learned / routing.uniform : 0.0, (long long)routing.cells);
      // Whether the BEV queries look anywhere in particular: near-uniform, query-independent attention
      // (entropy ~1, spread ~0) means every BEV cell reads the same average of the images.
      std::printf("  projector attention (entropy of uniform, spread):");
      for (int64_t p = 0; p < int64_t(trace.kv.size()); ++p) {
        const eval::AttentionMaps::Selectivity sel = (p + 1 == int64_t(trace.kv.size()) ? att : eval::projector_attention(*model, cams, trace, p)).selectivity();
        std::printf(" %lld: %.3f, %.3f%s", (long long)p, sel.entropy, sel.spread, p + 1 < int64_t(trace.kv.size()) ? ";" : "\n");
      }
    }
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "vigt-render: error: %s\n", e.what());
    return 1;
  }
}

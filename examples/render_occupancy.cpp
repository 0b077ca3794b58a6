// Render what a trained checkpoint believes is occupied, from a virtual camera you place anywhere.
//
//   ./build/examples/render_occupancy --weights runs/tiny/best.safetensors --data synth:seed=1,scenes=8
//       [--index 0] [--eye -4,0,10] [--target 12,0,0] [--fov 90] [--size 256] [--out occupancy.png]
//
// The steps, each one call into the project (nothing here is a copy of the renderer):
//   1. apps::load_model (vigt/apps/evaluation.cpp): the model config from the checkpoint's metadata,
//      then the weights;
//   2. apps::EvalSource::frame + apps::frame_cameras: one frame's cameras, preprocessed;
//   3. ViGT::encode (vigt/vigt_model.cpp): the cameras become the BEV feature map [1, F, H, W];
//   4. eval::FoldedDecoder (vigt/eval/model_field.cpp): the implicit decoder as a field
//      point -> occupancy logit (the fast folded form of ViGT::decode);
//   5. eval::PinholeCamera::look_at + eval::render_occupancy_image (vigt/eval/render.cpp): one ray
//      per pixel, alpha-composited through the field, coloured by height (turbo);
//   6. eval::write_png (vigt/eval/outputs.cpp).
// When the frame has ground-truth voxels (synthetic data does), --truth PATH renders them from the
// same camera through eval::oracle_field, for comparison.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <sstream>

#include "autograd/grad_mode.h"
#include "vigt/apps/evaluation.h"
#include "vigt/eval/model_field.h"
#include "vigt/eval/oracle_field.h"
#include "vigt/eval/outputs.h"
#include "vigt/eval/render.h"

using namespace vigt;

namespace {

std::array<double, 3> parse_point(const std::string& text, const char* option) {
  std::array<double, 3> p{};
  std::stringstream ss(text);
  char comma1 = 0, comma2 = 0;
  if (!(ss >> p[0] >> comma1 >> p[1] >> comma2 >> p[2]) || comma1 != ',' || comma2 != ',' || !ss.eof())
    throw std::invalid_argument(std::string(option) + " " + text + ": expected x,y,z in metres (ego frame)");
  return p;
}

// Share of pixels the render did not leave black (something occupied along the ray), and the mean
// rendered depth over those pixels (depth is 0 where a ray met nothing or missed the ROI).
void coverage(const eval::ImageResult& r, double& lit, double& mean_depth) {
  int64_t n = 0;
  double sum = 0;
  for (size_t p = 0; p < r.depth.size(); ++p)
    if (std::max({r.rgb[3 * p], r.rgb[3 * p + 1], r.rgb[3 * p + 2]}) > 1.0f / 255) {
      ++n;
      sum += r.depth[p];
    }
  lit = r.depth.empty() ? 0 : double(n) / double(r.depth.size());
  mean_depth = n ? sum / double(n) : 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"render_occupancy: a checkpoint's occupancy from a virtual camera"};
  std::string weights, data_spec, out = "occupancy.png", truth, eye_text = "-4,0,10", target_text = "12,0,0";
  int64_t index = 0, size = 256;
  double fov = 90;
  app.add_option("--weights", weights, "vigt-train checkpoint (or run folder: its newest)")->required();
  app.add_option("--data", data_spec, "synth:seed=S,scenes=N or a folder of frames")->required();
  app.add_option("--index", index, "which frame of the data");
  app.add_option("--eye", eye_text, "camera position x,y,z (ego metres: x forward, y left, z up)");
  app.add_option("--target", target_text, "point the camera looks at, x,y,z");
  app.add_option("--fov", fov, "vertical field of view (degrees)");
  app.add_option("--size", size, "image width = height (pixels)");
  app.add_option("--out", out, "PNG to write");
  app.add_option("--truth", truth, "also render the ground-truth voxels to this PNG");
  CLI11_PARSE(app, argc, argv);
  try {
    const auto eye = parse_point(eye_text, "--eye"), target = parse_point(target_text, "--target");
    auto model = apps::load_model(weights, "");                                              // 1
    NoGradGuard no_grad;
    apps::EvalSource source(data_spec);
    if (index < 0 || index >= source.size())
      throw std::invalid_argument("--index " + std::to_string(index) + ": the data has " + std::to_string(source.size()) + " frames");
    std::optional<data::Occ3DLabels> gt;
    const data::Frame frame = source.frame(index, &gt);
    const model::CameraSet cams = apps::frame_cameras(frame, model->config.image_short_side);  // 2
    const Tensor bev = model->encode({cams});                                               // 3 [1, F, H, W]
    const eval::LogitField field = eval::folded_field(std::make_shared<eval::FoldedDecoder>(*model->decoder, bev));  // 4
    const eval::PinholeCamera camera = eval::PinholeCamera::look_at(eye, target, fov, size, size);
    eval::Roi roi;
    roi.min = model->config.roi_min;
    roi.max = model->config.roi_max;
    const eval::ImageResult image = eval::render_occupancy_image(field, camera, roi);        // 5
    eval::write_png(out, eval::to_rgb8(image.rgb), image.width, image.height);               // 6
    double hit = 0, depth = 0;
    coverage(image, hit, depth);
    std::printf("%s: frame %lld (%s), %zu cameras, BEV %s, %lldx%lld from (%g, %g, %g) to (%g, %g, %g): %.1f%% of pixels lit, mean depth %.1f m\n",
                out.c_str(), (long long)index, source.info(index).name.c_str(), cams.images.size(), shape_str(bev.shape()).c_str(),
                (long long)size, (long long)size, eye[0], eye[1], eye[2], target[0], target[1], target[2], 100 * hit, depth);
    if (!truth.empty()) {
      if (!gt) throw std::runtime_error("--truth: frame " + std::to_string(index) + " of " + data_spec + " has no ground-truth voxels");
      eval::VoxelGrid grid;
      grid.origin = model->config.roi_min;
      grid.nx = gt->shape[0], grid.ny = gt->shape[1], grid.nz = gt->shape[2];
      const auto sem = std::make_shared<const std::vector<uint8_t>>(gt->semantics);
      const eval::ImageResult t = eval::render_occupancy_image(eval::oracle_field(sem, grid), camera, roi);
      eval::write_png(truth, eval::to_rgb8(t.rgb), t.width, t.height);
      coverage(t, hit, depth);
      std::printf("%s: ground truth from the same camera: %.1f%% of pixels lit, mean depth %.1f m\n", truth.c_str(), 100 * hit, depth);
    }
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "render_occupancy: error: %s\n", e.what());
    return 1;
  }
}

#pragma once
// The evaluation that vigt-eval and vigt-render run, frame by frame: render the LiDAR rays through
// an occupancy field, voxelize the camera-visible grid, and score both against the ground truth
// (domain.md 2). The field is any eval::LogitField, so the oracle tests run this very code.
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "data/frame.h"
#include "data/occ3d.h"
#include "vigt/apps/dataset.h"
#include "vigt/eval/metrics.h"
#include "vigt/eval/render.h"
#include "vigt/vigt_model.h"

namespace vigt::apps {

struct EvalOptions {
  eval::RayOptions rays;        // step 0.05 m, normalized depth, stop at T < 1e-4, ROI
  eval::VoxelOptions voxels;    // 200 x 200 x 16, 8 seeded points, threshold 0.5
  int64_t max_rays = 2048;      // LiDAR rays scored per frame (evenly spaced subsample; <= 0: all)
  double min_range = 1.0;       // AbsRel skips GT ranges below this (m)
  double ground_margin = 0.6;   // non-ground voxels / object rays: >= this above the ground height (m)
  bool voxels_enabled = true;
};

struct FrameMetrics {
  SampleInfo info;
  int64_t rays = 0, object_rays = 0;
  double absrel = eval::kNaN, absrel_object = eval::kNaN;
  eval::ChamferResult chamfer, chamfer_object;
  // Mask b of domain.md 2.1: the scored rays whose GT return projects into >= 1 camera image.
  int64_t visible_rays = 0;
  double absrel_visible = eval::kNaN;
  eval::ChamferResult chamfer_visible;
  double mean_opacity = eval::kNaN;  // health: mean accumulated opacity of the scored rays
  eval::DepthBias depth_bias;         // health: fractions of the scored rays rendered < 0.8x / > 1.2x their range
  bool has_voxels = false;
  eval::VoxelCounts voxels, voxels_nonground;  // inside mask_camera (minus the ego box)
  int64_t queries = 0;
  double seconds = 0;
};

// What vigt-render writes besides the numbers.
struct FrameOutputs {
  std::vector<float> rendered_points, gt_points;  // [rays, 3] ego frame
  std::vector<float> rendered_depth, gt_range;    // [rays]
  std::vector<uint8_t> predicted_voxels;          // [200*200*16] (empty without GT or voxels off)
};

// The scored rays of a frame (domain.md 2.1, mask a): GT points strictly inside the ROI, outside
// the ego box (options.rays.ego_box; load_frame drops those already, but a frame loaded without
// that filter must score the same rays) and with range >= min_range, evenly subsampled to
// max_rays. Returns their indices into frame.points.
std::vector<int64_t> select_rays(const data::Frame& frame, const EvalOptions& options);

// Mask b of domain.md 2.1: 1 where the ego-frame point points[i] (f32 [n, 3]) projects into at
// least one of the frame's camera images (ego_to_cam, then the intrinsics; in front of the camera,
// z > 1e-6 m, and inside [0, width) x [0, height) in pixels, pixel centres at i + 0.5). No
// occlusion test: the pixel-aligned baselines are sampled wherever a LiDAR point projects.
std::vector<uint8_t> camera_visible(const data::Frame& frame, const float* points, int64_t n);

// The scored voxel set: mask_camera minus voxels whose centre lies in the ego box (the release zeroes
// the ego box, so no model can predict them; the car itself is not scene geometry).
std::vector<uint8_t> voxel_score_mask(const data::Occ3DLabels& gt, const eval::VoxelGrid& grid, const eval::EgoBoxZero& ego);

// Scores one frame. gt may be null (AbsRel / CD only). outputs: optional, filled when given.
FrameMetrics evaluate_frame(const eval::LogitField& field, const data::Frame& frame, const SampleInfo& info,
                            const data::Occ3DLabels* gt, const EvalOptions& options, FrameOutputs* outputs = nullptr);

// Frames with their ground truth: "synth:seed=S,scenes=N[,res=R]" (generated with GT for every
// scene) or a folder (GT from <scene>/labels.npz or <scene>/occupancy.npz when present).
class EvalSource {
 public:
  explicit EvalSource(const std::string& spec);
  int64_t size() const;
  SampleInfo info(int64_t index) const;
  // The frame and, when there is one, its ground truth.
  data::Frame frame(int64_t index, std::optional<data::Occ3DLabels>* gt) const;
  // Indices of the given splits (comma-separated); when none matches, every index.
  std::vector<int64_t> indices(const std::string& splits) const;

 private:
  std::string spec_;
  bool synth_ = false;
  SynthSpec synth_spec_;
  std::unique_ptr<FrameSource> folder_;
  std::string root_;
};

// Per rig family and overall: the means over frames (and pooled voxel counts).
struct Aggregate {
  int64_t frames = 0, voxel_frames = 0;
  eval::RunningMean absrel, chamfer, accuracy, completeness, absrel_object, chamfer_object, opacity;
  eval::RunningMean absrel_visible, chamfer_visible, visible_fraction, rays_short, rays_long;
  eval::RunningMean f1, iou, f1_nonground, iou_nonground;
  eval::VoxelCounts pooled, pooled_nonground;
  void add(const FrameMetrics& m);
};

struct EvalReport {
  std::vector<std::string> families;        // in first-seen order
  std::map<std::string, Aggregate> by_family;
  Aggregate overall;
  std::vector<FrameMetrics> frames;
  void add(const FrameMetrics& m);
};

// The paper's Table 2 (AbsRel and CD per rig family) and Table 1 (F1, IoU) as text.
std::string format_tables(const EvalReport& report, const std::string& method);
// JSON: {"absrel": {"overall": x, "<family>": y, ...}, "chamfer": ..., "f1", "iou", "f1_nonground",
// "iou_nonground", "absrel_object", "chamfer_object", "absrel_visible", "chamfer_visible",
// "visible_fraction", "rays_short", "rays_long", pooled variants, counts, per-frame rows}.
std::string report_json(const EvalReport& report, bool include_frames);

// Loads weights (a vigt-train checkpoint, a folder of them: newest, or official-key safetensors)
// into a model built from config_path, or else from the checkpoint's "model_config" metadata.
std::unique_ptr<model::ViGT> load_model(const std::string& weights, const std::string& config_path);

// Preprocessed cameras of a frame for the model; drop_last removes that many non-front cameras
// (the last ones in frame order), for the camera-dropout robustness run.
model::CameraSet frame_cameras(const data::Frame& frame, int64_t short_side, int64_t drop_last = 0);

// Writes predicted voxels as an Occ3D-style labels.npz: semantics = 0 (occupied, class unknown) or
// 17 (free), and the GT masks when given (else all ones).
void write_predicted_labels(const std::string& path, const std::vector<uint8_t>& occupied, const data::Occ3DLabels* gt);

}  // namespace vigt::apps

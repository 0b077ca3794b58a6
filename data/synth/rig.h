#pragma once
// Sensor rigs (domain.md 5.4): nominal camera + LiDAR layouts of three real datasets, each with
// per-scene jitter, plus a "wild" family with much larger perturbations.
//
//   nuscenes6  six cameras (nuScenes calibration values), one 32-beam LIDAR_TOP (HDL-32E)
//   av2_7      seven ring cameras (the front one portrait), two stacked 32-beam LiDARs
//   waymo5     five cameras, no rear coverage, one 64-beam LiDAR           <- HELD OUT
//   wild       the nuscenes6 or av2_7 layout with yaw +-8 deg, focal +-15 %, mount height
//              +-0.3 m, and a 32- or 64-beam LiDAR
//
// Held out: waymo5 never appears in the train or val splits (sample.h), so a model trained on the
// others is tested on an unseen rig, including its missing rear view (domain.md 5.4 suggests it).
//
// Frames: ego x forward, y left, z up; cameras OpenCV (x right, y down, z along the optical axis);
// the intrinsics act on pixel coordinates whose pixel (i, j) covers [i, i+1) x [j, j+1), i.e.
// its centre is at (i + 0.5, j + 0.5); projection u = fx x/z + cx gives that continuous coordinate
// (the nuScenes convention: no half-pixel offset in K).
#include <cstdint>
#include <string>
#include <vector>

#include "data/synth/geometry.h"

namespace vigt::synth {

enum class RigFamily : uint8_t { nuscenes6, av2_7, waymo5, wild };
constexpr RigFamily kHeldOutFamily = RigFamily::waymo5;
constexpr int kNumFamilies = 4;

const char* family_name(RigFamily family);
// Throws std::invalid_argument naming the value and the valid names.
RigFamily family_from_name(const std::string& name);

struct CameraModel {
  std::string name;          // channel name, e.g. "CAM_FRONT" or "ring_front_center"
  int width = 0, height = 0;  // pixels
  double fx = 0, fy = 0, cx = 0, cy = 0;  // pixels
  Rigid cam_to_ego;          // [p_ego] = R [p_cam] + t
  bool is_front = false;
};

struct LidarModel {
  std::string name;          // "LIDAR_TOP", "LIDAR_UP", ...
  Rigid lidar_to_ego;        // sensor -> ego; the origin of every ray of this unit
  std::vector<double> elevations_deg;  // one per ring; ring index = position in this list
  int azimuth_steps = 1024;  // rays per ring per revolution
  double min_range = 1.0, max_range = 70.0;  // metres
};

struct Rig {
  RigFamily family = RigFamily::nuscenes6;
  RigFamily layout = RigFamily::nuscenes6;  // the nominal layout used (differs from family for wild)
  std::vector<CameraModel> cameras;         // in the order load_frame() returns them
  std::vector<LidarModel> lidars;
};

// Builds the rig of one sample.
//   family:        which layout family (see the table above)
//   sample_seed:   the sample's key; the jitter is a pure function of it (own random stream)
//   short_side:    rendered image short side in pixels (>= 8); each camera keeps its native aspect
//   azimuth_steps: LiDAR rays per ring per revolution; 0 picks the family default (nuscenes6 1024,
//                  av2_7 2 x 512, waymo5 512, so every family gives ~16-33k rays)
// Throws std::invalid_argument for short_side < 8 or azimuth_steps < 0.
Rig make_rig(RigFamily family, uint64_t sample_seed, int short_side, int azimuth_steps = 0);

}  // namespace vigt::synth

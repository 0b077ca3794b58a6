#pragma once
// One multi-camera + LiDAR frame in the nuScenes-style layout of shared/data/nuscenes-sample:
//   <dir>/calib.json          calibration, ids, file names (schema: that folder's README)
//   <dir>/<camera files>      JPEG or PNG, one per camera listed in calib.json
//   <dir>/<lidar file>.pcd.bin little-endian float32 x,y,z,intensity,ring (20 bytes per point)
// load_frame() turns it into what training and evaluation consume: RGB images, per-camera
// calibration, and the LiDAR returns in the ego frame with their ray origins.
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "data/image_io.h"
#include "tensor/tensor.h"

namespace vigt::data {

// The demo / fixture camera order (shared/fixtures/official-micro/README.md, "Camera order"). The
// official code only needs which camera is the front one; keeping its order lets tests compare
// per-camera tensors with the fixture index by index.
inline const std::vector<std::string>& demo_camera_order() {
  static const std::vector<std::string> order = {"CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT",
                                                 "CAM_BACK_LEFT",  "CAM_BACK",  "CAM_BACK_RIGHT"};
  return order;
}

struct CameraView {
  std::string channel;            // e.g. "CAM_FRONT"
  std::filesystem::path file;     // absolute or relative to the working directory, as opened
  Tensor image;                   // u8 [3, H, W], RGB, contiguous (undefined with load_images=false)
  Tensor intrinsics;              // f64 [3, 3], pixels: (fx, s, cx; 0, fy, cy; 0, 0, 1)
  Tensor cam_to_ego;              // f64 [4, 4], static mounting: [p_ego;1] = cam_to_ego [p_cam;1]
  // f64 [4, 4]: maps this frame's ego-frame points (`Frame::points`) into the camera. With a
  // motion-compensated T_lidar_to_cam in calib.json (nuScenes) it is T_lidar_to_cam @ inv(T_lidar_to_ego),
  // which differs from inv(cam_to_ego) by decimetres on a moving car; else inv(cam_to_ego).
  Tensor ego_to_cam;
  int64_t width = 0, height = 0;  // from the decoded image (or calib.json when images are skipped)
  int64_t timestamp_us = 0;       // 0 when calib.json gives none
  bool is_front = false;
};

// Ego-vehicle box whose returns are dropped (domain.md 1.1; the official notebook): strict
// x_min < x < x_max and |y| < half_width in the ego frame, no z test.
struct EgoBox {
  double x_min = -1.0, x_max = 3.5, half_width = 1.0;
  bool contains(double x, double y) const { return x > x_min && x < x_max && y > -half_width && y < half_width; }
};

struct LoadOptions {
  // Returns closer than this to their sensor (3D range, metres) are the car's own roof and body
  // (README of the sample: 8526 points below 2.5 m, none in [2.5, 3.0)). Kept: range >= min_range.
  double min_range = 2.5;
  bool drop_ego_box = true;
  EgoBox ego_box;
  bool load_images = true;  // false: calibration and LiDAR only (images stay undefined)
  // libjpeg-turbo by default: it decodes exactly as PIL does, so the preprocessed images equal
  // the official demo's bit for bit; stb stays selectable (within 1 level, data/image_io.h).
  JpegDecoder jpeg_decoder = JpegDecoder::libjpeg_turbo;
};

struct FilterCounts {
  int64_t raw = 0;            // points in the sweep file(s)
  int64_t near_range = 0;     // dropped: range < min_range
  int64_t ego_box = 0;        // dropped: inside the ego box (counted after the range filter)
  int64_t kept = 0;
};

struct Frame {
  std::filesystem::path dir;
  std::string dataset, scene_name, scene_token, sample_token;  // empty when calib.json gives none
  int64_t timestamp_us = 0;

  std::vector<CameraView> cameras;  // demo order for the nuScenes channels, then the others
  int64_t front_camera_idx = -1;    // index into cameras of the one with is_front

  Tensor points;       // f32 [N, 3], ego frame (x forward, y left, z up), metres
  Tensor intensity;    // f32 [N], 0..255 as on disk
  Tensor ring;         // i32 [N], laser ring index
  Tensor ray_origins;  // f32 [N, 3], ego frame: the position of the sensor that measured each point
  Tensor lidar_to_ego;   // f64 [4, 4] of the (first) LiDAR
  Tensor ego_to_global;  // f64 [4, 4], undefined when calib.json gives none
  FilterCounts counts;

  // Index of the camera with this channel name, or -1.
  int64_t camera_index(const std::string& channel) const;
};

// Loads <dir>/calib.json and the files it names. Throws DataError naming the file and the problem
// for anything missing, malformed, non-finite or non-rigid (see tests/data/test_frame_errors.cpp).
Frame load_frame(const std::filesystem::path& dir, const LoadOptions& options = {});

// The raw sweep: f32 [N, 5] = x, y, z, intensity, ring in the sensor frame, as stored.
// Throws DataError for a missing or empty file, a size that is not a multiple of 20 bytes, or a
// non-finite value (naming the first bad point).
Tensor read_lidar_sweep(const std::filesystem::path& path);

// Inverse of a rigid transform, f64 [4, 4] -> f64 [4, 4]: [R^T, -R^T t; 0 0 0 1].
Tensor rigid_inverse(const Tensor& transform);

// Checks a rigid transform f64 [4, 4]: finite, bottom row (0,0,0,1), R^T R = I within `tolerance`
// and det R > 0. Returns an empty string when fine, else what is wrong.
std::string rigid_problem(const Tensor& transform, double tolerance = 1e-5);

// Each camera's place in the rig order: 0 for the front camera, then counter-clockwise (to the
// left) around the car, ranked by the heading of its optical axis. It gives the optional
// camera-slot embedding (domain.md 5.11) one convention across rigs whose files list cameras in
// different orders; only the ranks reach the model, never an angle or a calibration value.
// Without a front camera, slot 0 is the camera listed first.
std::vector<int64_t> rig_slots(const Frame& frame);

}  // namespace vigt::data

#pragma once
// Volume rendering of an occupancy field (vigt-reference.md 3.1-3.4, domain.md 4): depth along rays,
// binary voxels, and the height-coloured RGB render from a virtual pinhole camera.
//
// Every renderer takes the field as a LogitField: a callable from n ego-frame points to n logits.
// The trained model (model_field.h), its folded fast path and the ground-truth oracle
// (oracle_field.h) all go through the same code, so an oracle test checks this file, not a copy.
//
// Work is done in rounds over all still-active rays (or undecided voxels): each round gathers a few
// samples of every active item into one batch of at most `chunk` points, calls the field once, and
// composites in sample order. The batch layout never depends on the thread count, and compositing
// stops at exactly the sample where a single ray marched alone would stop, so results do not depend
// on `chunk` either.
#include <array>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace vigt::eval {

// The region of interest, ego frame, metres (the release's model.roi).
struct Roi {
  std::array<double, 3> min{-40.0, -40.0, -1.0};
  std::array<double, 3> max{40.0, 40.0, 5.4};
};

// points: f32 [n, 3] row-major, ego-frame metres; logits: f32 [n] written by the callee
// (occupancy probability = sigmoid(logit)). May be called with n = 0. Must be deterministic.
using LogitField = std::function<void(const float* points, int64_t n, float* logits)>;

// Ego box whose occupancy the release zeroes (x in (-1, 3.5), |y| < 1, strict, no z test).
struct EgoBoxZero {
  bool enabled = true;
  double x_min = -1.0, x_max = 3.5, half_width = 1.0;
  bool contains(double x, double y) const {
    return enabled && x > x_min && x < x_max && y > -half_width && y < half_width;
  }
};

enum class DepthMode {
  normalized,          // release / nerfacc: sum(w t) / max(sum w, 1.19e-7); 0 when nothing is hit
  unnormalized,        // paper Eq. 3: sum(w t) (leftover transmittance acts as a background at 0)
  background_at_exit,  // sum(w t) + T_end * t_exit
};
const char* depth_mode_name(DepthMode mode);
DepthMode parse_depth_mode(const std::string& name);  // "normalized" | "eq3" | "exit"; throws otherwise

struct RayOptions {
  Roi roi;
  double step = 0.05;  // metres; intervals [k step, (k+1) step] from the ray origin, queried at midpoints
  DepthMode mode = DepthMode::normalized;
  // Early termination once the transmittance T drops below this (0 disables). The depth then
  // changes by at most stop/(1-stop) * (t_exit - t_entry) (normalized), stop * t_exit (eq3) or
  // stop * (t_exit - t_stop) (exit); at 1e-4 and the 57 m diagonal of the ROI: <= 5.7 mm.
  double stop_transmittance = 1e-4;
  int64_t chunk = 65536;   // points per field call
  EgoBoxZero ego_box;      // samples inside it have alpha 0 and are never queried
  // Optional per-sample colour: turbo(z) between these heights, composited over black (3.4).
  bool height_colour = false;
  double colour_z_min = -1.0, colour_z_max = 2.5;
};

struct RayResult {
  std::vector<float> depth;    // [n] metres along the unit direction (0 = nothing hit / missed the ROI)
  std::vector<float> opacity;  // [n] accumulated sum of weights (1 - leftover transmittance)
  std::vector<float> t_exit;   // [n] ROI exit distance (0 when the ray misses the ROI)
  std::vector<float> rgb;      // [n, 3] in [0, 1] when height_colour
  int64_t queries = 0;         // field evaluations made
};

// Ray/box slab test: the ray o + t d (d need not be unit) meets the box for t in [t0, t1].
// Returns false when it misses. t0 may be negative (origin inside).
bool ray_box(const double o[3], const double d[3], const Roi& roi, double& t0, double& t1);

// Renders n rays. origins, dirs: f32 [n, 3] row-major, ego frame; dirs are normalised here (a zero
// direction throws). Depth is measured along the normalised direction.
RayResult render_rays(const LogitField& field, const float* origins, const float* dirs, int64_t n,
                      const RayOptions& options = {});

// The Occ3D voxel grid: nx * ny * nz voxels of `voxel` metres from `origin`, indexed [x][y][z].
struct VoxelGrid {
  std::array<double, 3> origin{-40.0, -40.0, -1.0};
  double voxel = 0.4;
  int64_t nx = 200, ny = 200, nz = 16;
  int64_t size() const { return nx * ny * nz; }
  int64_t index(int64_t i, int64_t j, int64_t k) const { return (i * ny + j) * nz + k; }
};

struct VoxelOptions {
  VoxelGrid grid;
  int points_per_voxel = 8;  // uniform random points inside each voxel (3.3)
  double threshold = 0.5;    // occupied when max probability >= threshold
  uint64_t seed = 0;         // the points are a pure function of (seed, voxel index, point index)
  int64_t chunk = 65536;
  EgoBoxZero ego_box;        // points inside it have probability 0
};

struct VoxelResult {
  std::vector<uint8_t> occupied;  // [nx * ny * nz], 0/1, [x][y][z] C order
  int64_t queries = 0;
  int64_t evaluated_voxels = 0;
};

// The i-th of the seeded points of voxel v: offsets in [0, 1)^3 (multiply by the voxel size).
std::array<double, 3> voxel_point_offset(uint64_t seed, int64_t voxel_index, int point_index);

// Binary voxels: max over the seeded points, >= threshold (compared as logit >= logit(threshold), so
// no sigmoid rounding enters). Early exit: a voxel stops at its first point over the threshold.
// only: optional [nx*ny*nz] mask; voxels where it is 0 are not evaluated and stay 0 (mask_camera).
VoxelResult render_voxels(const LogitField& field, const VoxelOptions& options = {}, const uint8_t* only = nullptr);

// The release's PinholeCamera (3.4): normalised intrinsics fy = 0.5 / tan(fovy/2), fx = fy / (W/H),
// cx = cy = 0.5; OpenCV axes (x right, y down, z forward); camera-to-ego rotation R and position t.
struct PinholeCamera {
  int64_t width = 512, height = 512;
  double fov_y_deg = 90.0;
  std::array<double, 9> rotation{1, 0, 0, 0, 1, 0, 0, 0, 1};  // row-major camera -> ego
  std::array<double, 3> position{0, 0, 0};                   // ego frame, metres
  // The release's lookat with up = +z (camera.py).
  static PinholeCamera look_at(const std::array<double, 3>& eye, const std::array<double, 3>& target,
                               double fov_y_deg, int64_t width, int64_t height);
  // Per pixel (row-major, v then u) the origin and unit direction through the pixel centre: [H*W, 3] each.
  void rays(std::vector<float>& origins, std::vector<float>& dirs) const;
};

// The release's occupancy render: rays through every pixel, AABB = ROI xy x [z_min, z_max],
// turbo(height) per sample, black background. Returns f32 [H, W, 3] in [0, 1] and the depth [H, W].
struct ImageResult {
  int64_t width = 0, height = 0;
  std::vector<float> rgb, depth;
};
ImageResult render_occupancy_image(const LogitField& field, const PinholeCamera& camera, const Roi& roi,
                                   double z_min = -1.0, double z_max = 2.5, int64_t chunk = 65536);

// matplotlib's turbo colour map, 256 entries, RGB in [0, 1].
const std::array<std::array<float, 3>, 256>& turbo_lut();
// turbo at floor(clip(x, 0, 1) * 255) (the release's index rule).
std::array<float, 3> turbo(double x);

}  // namespace vigt::eval

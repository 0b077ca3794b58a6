#pragma once
// Spinning-LiDAR simulation (domain.md 5.6): one ray per (ring, azimuth step) from the unit's
// origin; the ego body box is part of the scene for these rays (its returns are kept in the sweep,
// as real nuScenes sweeps keep the roof returns, and load_frame's range and ego-box filters drop
// them); range noise, angle jitter, random / glass / weak-return dropout, and intensity.
#include <cstdint>
#include <vector>

#include "data/synth/raycast.h"
#include "data/synth/rig.h"

namespace vigt::synth {

// The ego car's body as the LiDAR sees it (ego frame, metres): a lower body over the whole ego
// box footprint (domain.md 5.2: x in [-1, 3.5], |y| < 1) up to the bonnet, and a narrower cabin
// up to the roof. A single box as tall as the ego box (1.6 m, 0.24 m under the nuScenes LiDAR)
// would block every beam below -13 deg sideways, about half of the HDL-32E; this shape blocks
// the beams below ~-15..-20 deg (~30 % of the rays), close to the 24.6 % of body returns in the
// real nuScenes sweep (shared/data/nuscenes-sample/README.md).
struct EgoBody {
  struct Box { Vec3 lo, hi; };
  std::vector<Box> boxes = {{{-1.0, -0.95, 0.0}, {3.5, 0.95, 0.95}}, {{-0.6, -0.8, 0.0}, {2.0, 0.8, 1.55}}};
};

struct LidarSweep {
  LidarModel model;
  // N x 5 float32 in the sensor frame: x, y, z (metres), intensity (0..255, integer-valued),
  // ring (integer-valued), exactly the nuScenes .pcd.bin record.
  std::vector<float> points;
  std::vector<uint8_t> ego_hit;  // per point: 1 when it is a return from the ego body
  int64_t rays = 0;              // rays cast (points + dropped + no-return)
  int64_t size() const { return int64_t(points.size() / 5); }
};

// Simulates one revolution of `lidar`.
//   caster:    the scene
//   lidar:     unit model (mount, rings, azimuth steps, range limits)
//   sweep_key: 64-bit key of this unit's random stream: ray i's noise uses Philox counter i, so
//              the sweep does not depend on evaluation order
//   ego:       ego body box (ego frame)
LidarSweep simulate_lidar(const RayCaster& caster, const LidarModel& lidar, uint64_t sweep_key, const EgoBody& ego = {});

}  // namespace vigt::synth

#pragma once
// Writing synthetic samples to disk in the layout data::load_frame() reads (the
// shared/data/nuscenes-sample layout), plus the ground truth and a scene index:
//
//   <out>/scenes.json                 index: seed, generator, config, per scene name / family / split
//   <out>/scene_000000/calib.json     format vigt-nuscenes-frame-calib/1 (README of the sample)
//   <out>/scene_000000/<CAMERA>.png   one 8-bit RGB PNG per camera
//   <out>/scene_000000/<LIDAR>.pcd.bin  float32 x, y, z, intensity, ring per point, sensor frame
//   <out>/scene_000000/occupancy.npz  val / heldout scenes: semantics, mask_lidar, mask_camera
//                                     (uint8 [200, 200, 16]) and ground_height (float32 [200, 200])
//
// Every byte is a function of (seed, scene count, config): PNGs via stb (deterministic zlib),
// JSON via nlohmann (round-trip doubles), the .npz with fixed timestamps. Samples are generated
// in parallel across scenes only, so the thread count changes nothing.
#include <cstdint>
#include <filesystem>
#include <string>

#include "data/synth/sample.h"

namespace vigt::synth {

// calib.json text of a sample (what write_sample stores).
std::string calib_json_text(const SynthSample& sample);

// Writes one sample into `dir` (created if missing; existing files of the same names are
// replaced). Throws data::DataError naming the file that could not be written.
void write_sample(const SynthSample& sample, const std::filesystem::path& dir);

// Generates and writes scenes 0 .. num_scenes-1 of `seed` under `out`, then out/scenes.json.
//   threads: worker threads (0 = hardware concurrency); the output is identical for any value.
// Throws std::invalid_argument for num_scenes < 1, data::DataError for unwritable paths.
void write_dataset(uint64_t seed, int64_t num_scenes, const std::filesystem::path& out, const SynthConfig& config = {},
                   int threads = 0);

// A preview image: the cameras (in rig order, 2 columns, upscaled x2) next to two bird's-eye
// views of the ROI [-40, 40]^2 (x up, y left, 0.2 m per pixel): LiDAR returns coloured by
// height, and the ground-truth semantics (top-most occupied voxel per column). The sample needs
// images and ground truth. Returns u8 [3, H, W].
Tensor render_preview(const SynthSample& sample);

// Writes an RGB u8 [3, H, W] tensor as PNG. Throws data::DataError naming the file on failure.
void write_png(const std::filesystem::path& path, const Tensor& image);

}  // namespace vigt::synth

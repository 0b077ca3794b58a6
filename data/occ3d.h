#pragma once
// Occ3D ground truth: the labels.npz of Occ3D-nuScenes (gts/<scene>/<token>/labels.npz), and the
// occupancy.npz vigt-synth writes (same arrays plus ground_height).
//   semantics    uint8 [200, 200, 16] ([x][y][z], C order): nuScenes-lidarseg class ids, 17 = free
//   mask_lidar   uint8 0/1, same shape: voxels observed by the accumulated LiDAR
//   mask_camera  uint8 0/1, same shape: voxels visible from a camera (the region Occ3D scores)
//   ground_height float32 [200, 200] (optional; vigt-synth only): ego-frame z of the ground surface
// The reader takes numpy's own output (np.savez and np.savez_compressed: stored or deflated zip
// entries, zip64 extras as numpy writes them) and checks every CRC-32. It is separate from
// data/synth/npz.h (stored entries only, in the synth layer above this one) so the data layer stays
// self-contained; deflate comes from stb's zlib decoder, which vigt_data already links.
#include <array>
#include <cstdint>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

namespace vigt::data {

struct NpyEntry {
  std::string descr;           // numpy dtype string, e.g. "|u1", "<f4"
  std::vector<int64_t> shape;  // C order
  std::vector<uint8_t> bytes;  // raw little-endian data
};

// Every array of an .npz by name (without ".npy"). Throws DataError naming the file and the
// problem: not a zip, an unsupported compression method, a CRC mismatch, a Fortran-order or
// malformed .npy header, a data size that does not match the shape.
std::map<std::string, NpyEntry> read_npz_entries(const std::filesystem::path& path);
std::map<std::string, NpyEntry> parse_npz_entries(const std::vector<uint8_t>& bytes, const std::string& name);

struct Occ3DLabels {
  std::array<int64_t, 3> shape{200, 200, 16};
  std::vector<uint8_t> semantics, mask_lidar, mask_camera;  // shape[0]*shape[1]*shape[2] each
  std::vector<float> ground_height;                         // shape[0]*shape[1], or empty
};

// Reads labels.npz / occupancy.npz; throws DataError when an array is missing, not uint8 (masks may
// also be numpy bool "|b1"), not 3-D, or the three shapes differ; ground_height is read when present
// and must be float32 [X, Y].
Occ3DLabels read_occ3d_labels(const std::filesystem::path& path);

}  // namespace vigt::data

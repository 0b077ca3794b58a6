#pragma once
// Files people look at: PNG images (turbo colour map) and PLY point clouds (height-coloured).
#include <cstdint>
#include <filesystem>
#include <vector>

namespace vigt::eval {

// rgb: u8 [height, width, 3] row-major. Throws naming the file when it cannot be written.
void write_png(const std::filesystem::path& path, const std::vector<uint8_t>& rgb, int64_t width, int64_t height);
// f32 [h, w, 3] in [0, 1] -> u8 (rounded, clipped).
std::vector<uint8_t> to_rgb8(const std::vector<float>& rgb);
// A scalar map [h, w] through turbo: (v - lo) / (hi - lo); non-finite values black. lo == hi picks the
// finite min / max.
std::vector<uint8_t> colourize(const std::vector<float>& values, double lo = 0, double hi = 0);

// Binary little-endian PLY: float x, y, z and uchar red, green, blue per vertex (MeshLab, CloudCompare
// and Open3D read it). points [n, 3] metres; colours by height: turbo((z - z_lo) / (z_hi - z_lo)).
void write_ply(const std::filesystem::path& path, const float* points, int64_t n, double z_lo = -1.0, double z_hi = 2.5);

// The BEV image [H, W] of a voxel grid: per column the height of the highest occupied voxel through
// turbo (black where the column is empty). occupied [nx*ny*nz] 0/1; rows = x (ego forward up the image:
// row 0 is the largest x), cols = y (left of the car on the left of the image).
std::vector<uint8_t> voxel_bev_image(const std::vector<uint8_t>& occupied, int64_t nx, int64_t ny, int64_t nz);

}  // namespace vigt::eval

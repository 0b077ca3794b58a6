#include "vigt/eval/oracle_field.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "vigt/eval/metrics.h"

namespace vigt::eval {

LogitField oracle_field(std::shared_ptr<const std::vector<uint8_t>> semantics, const VoxelGrid& grid,
                        std::shared_ptr<const std::vector<float>> ground_height, OracleOptions opt) {
  if (!semantics || int64_t(semantics->size()) != grid.size()) throw std::invalid_argument("oracle_field: semantics size does not match the grid");
  const bool surface = opt.mode == OracleOptions::Mode::surface;
  if (surface && (!ground_height || int64_t(ground_height->size()) != grid.nx * grid.ny))
    throw std::invalid_argument("oracle_field: surface mode needs a ground height per column");
  return [semantics, grid, ground_height, opt, surface](const float* pts, int64_t n, float* logits) {
    const auto& sem = *semantics;
    // Eroded objects: every corner of the cube p +- erode lies in a non-ground occupied voxel.
    auto object_at = [&](double x, double y, double z) {
      const double e = opt.erode;
      for (int c = 0; c < 8; ++c) {
        const int64_t ci = int64_t(std::floor((x + (c & 1 ? e : -e) - grid.origin[0]) / grid.voxel));
        const int64_t cj = int64_t(std::floor((y + (c & 2 ? e : -e) - grid.origin[1]) / grid.voxel));
        const int64_t ck = int64_t(std::floor((z + (c & 4 ? e : -e) - grid.origin[2]) / grid.voxel));
        // Clamped at the grid's faces: geometry continues past the ROI (a wall above 5.4 m), so the
        // ROI boundary must not erode it.
        const uint8_t l = sem[size_t(grid.index(std::clamp<int64_t>(ci, 0, grid.nx - 1), std::clamp<int64_t>(cj, 0, grid.ny - 1),
                                                std::clamp<int64_t>(ck, 0, grid.nz - 1)))];
        if (l == kFreeLabel || is_ground_class(l)) return false;
      }
      return true;
    };
    for (int64_t q = 0; q < n; ++q) {
      const double x = pts[3 * q], y = pts[3 * q + 1], z = pts[3 * q + 2];
      const double fi = (x - grid.origin[0]) / grid.voxel, fj = (y - grid.origin[1]) / grid.voxel, fk = (z - grid.origin[2]) / grid.voxel;
      const int64_t i = int64_t(std::floor(fi)), j = int64_t(std::floor(fj)), k = int64_t(std::floor(fk));
      bool occ = false;
      if (i >= 0 && j >= 0 && i < grid.nx && j < grid.ny) {
        const uint8_t label = (k >= 0 && k < grid.nz) ? sem[size_t(grid.index(i, j, k))] : kFreeLabel;
        if (!surface) {
          occ = label != kFreeLabel;
        } else if (label != kFreeLabel && !is_ground_class(label) && object_at(x, y, z)) {
          occ = true;
        } else {
          // Bilinear ground height between column centres, clamped at the grid edge.
          const auto& gh = *ground_height;
          const double ci = std::clamp(fi - 0.5, 0.0, double(grid.nx - 1)), cj = std::clamp(fj - 0.5, 0.0, double(grid.ny - 1));
          const int64_t i0 = int64_t(ci), j0 = int64_t(cj);
          const int64_t i1 = std::min(i0 + 1, grid.nx - 1), j1 = std::min(j0 + 1, grid.ny - 1);
          const double a = ci - double(i0), b = cj - double(j0);
          const double h = (1 - a) * (1 - b) * gh[size_t(i0 * grid.ny + j0)] + (1 - a) * b * gh[size_t(i0 * grid.ny + j1)] +
                           a * (1 - b) * gh[size_t(i1 * grid.ny + j0)] + a * b * gh[size_t(i1 * grid.ny + j1)];
          occ = z <= h;
        }
      }
      logits[q] = occ ? opt.logit : -opt.logit;
    }
  };
}

}  // namespace vigt::eval

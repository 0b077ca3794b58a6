#include "vigt/eval/outputs.h"

#include <stb/stb_image_write.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <stdexcept>
#include <string>

#include "vigt/eval/render.h"

namespace vigt::eval {

void write_png(const std::filesystem::path& path, const std::vector<uint8_t>& rgb, int64_t w, int64_t h) {
  if (w < 1 || h < 1 || int64_t(rgb.size()) != w * h * 3) throw std::invalid_argument(path.string() + ": image buffer does not match " + std::to_string(w) + "x" + std::to_string(h) + "x3");
  if (!stbi_write_png(path.string().c_str(), int(w), int(h), 3, rgb.data(), int(w * 3)))
    throw std::runtime_error(path.string() + ": cannot write the PNG");
}

std::vector<uint8_t> to_rgb8(const std::vector<float>& rgb) {
  std::vector<uint8_t> o(rgb.size());
  for (size_t i = 0; i < rgb.size(); ++i) {
    const float v = std::isfinite(rgb[i]) ? std::clamp(rgb[i], 0.0f, 1.0f) : 0.0f;
    o[i] = uint8_t(std::lround(v * 255.0f));
  }
  return o;
}

std::vector<uint8_t> colourize(const std::vector<float>& values, double lo, double hi) {
  if (lo == hi) {
    lo = 1e300, hi = -1e300;
    for (float v : values)
      if (std::isfinite(v)) lo = std::min(lo, double(v)), hi = std::max(hi, double(v));
    if (lo > hi) lo = 0, hi = 1;
    if (lo == hi) hi = lo + 1;
  }
  std::vector<uint8_t> o(values.size() * 3, 0);
  for (size_t i = 0; i < values.size(); ++i) {
    if (!std::isfinite(values[i])) continue;
    const auto c = turbo((double(values[i]) - lo) / (hi - lo));
    for (int k = 0; k < 3; ++k) o[3 * i + size_t(k)] = uint8_t(std::lround(c[size_t(k)] * 255.0f));
  }
  return o;
}

void write_ply(const std::filesystem::path& path, const float* points, int64_t n, double z_lo, double z_hi) {
  std::FILE* f = std::fopen(path.string().c_str(), "wb");
  if (!f) throw std::runtime_error(path.string() + ": cannot open for writing");
  const std::string header = "ply\nformat binary_little_endian 1.0\ncomment vigt-render: ego frame, metres, coloured by height\nelement vertex " +
                             std::to_string(n) +
                             "\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n";
  bool ok = std::fwrite(header.data(), 1, header.size(), f) == header.size();
  std::vector<unsigned char> rec(15);
  for (int64_t i = 0; i < n && ok; ++i) {
    std::memcpy(rec.data(), points + 3 * i, 12);  // x86 is little-endian, as the header says
    const auto c = turbo((double(points[3 * i + 2]) - z_lo) / (z_hi - z_lo));
    for (int k = 0; k < 3; ++k) rec[size_t(12 + k)] = uint8_t(std::lround(c[size_t(k)] * 255.0f));
    ok = std::fwrite(rec.data(), 1, rec.size(), f) == rec.size();
  }
  if (std::fclose(f) != 0 || !ok) throw std::runtime_error(path.string() + ": write failed");
}

std::vector<uint8_t> voxel_bev_image(const std::vector<uint8_t>& occ, int64_t nx, int64_t ny, int64_t nz) {
  if (int64_t(occ.size()) != nx * ny * nz) throw std::invalid_argument("voxel_bev_image: grid size mismatch");
  std::vector<uint8_t> img(size_t(nx * ny * 3), 0);
  for (int64_t i = 0; i < nx; ++i)
    for (int64_t j = 0; j < ny; ++j)
      for (int64_t k = nz - 1; k >= 0; --k)
        if (occ[size_t((i * ny + j) * nz + k)]) {
          const auto c = turbo(double(k) / double(std::max<int64_t>(nz - 1, 1)));
          const size_t p = size_t(((nx - 1 - i) * ny + (ny - 1 - j)) * 3);
          for (int ch = 0; ch < 3; ++ch) img[p + size_t(ch)] = uint8_t(std::lround(c[size_t(ch)] * 255.0f));
          break;
        }
  return img;
}

}  // namespace vigt::eval

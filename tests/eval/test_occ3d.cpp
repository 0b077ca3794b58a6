// The Occ3D labels.npz reader on files with the real structure: uint8 semantics, mask_lidar and
// mask_camera of 200 x 200 x 16, written as numpy does (np.savez: stored; np.savez_compressed:
// deflate; both with numpy's zip64 local-header extras), plus the malformed cases.
#include <doctest/doctest.h>
#include <zlib.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "data/data_error.h"
#include "data/occ3d.h"
#include "data/synth/npz.h"

using namespace vigt;
namespace fs = std::filesystem;

namespace {

void put(std::vector<uint8_t>& b, uint64_t v, int n) {
  for (int i = 0; i < n; ++i) b.push_back(uint8_t(v >> (8 * i)));
}

// A zip like Python's zipfile with force_zip64=True (what numpy's savez does): local headers carry
// sizes 0xFFFFFFFF and a zip64 extra; the central directory holds the 32-bit sizes.
std::vector<uint8_t> numpy_style_npz(const std::vector<synth::NpyArray>& arrays, bool compressed) {
  std::vector<uint8_t> out, cd;
  int count = 0;
  for (const auto& a : arrays) {
    const std::vector<uint8_t> npy = synth::npy_bytes(a);
    std::vector<uint8_t> body = npy;
    if (compressed) {
      z_stream z{};
      REQUIRE(deflateInit2(&z, 6, Z_DEFLATED, -15, 8, Z_DEFAULT_STRATEGY) == Z_OK);  // raw deflate, as zip stores it
      body.resize(deflateBound(&z, uLong(npy.size())));
      z.next_in = const_cast<Bytef*>(npy.data());
      z.avail_in = uInt(npy.size());
      z.next_out = body.data();
      z.avail_out = uInt(body.size());
      REQUIRE(deflate(&z, Z_FINISH) == Z_STREAM_END);
      body.resize(z.total_out);
      deflateEnd(&z);
    }
    const uint32_t crc = uint32_t(::crc32(0, npy.data(), uInt(npy.size())));
    const std::string name = a.name + ".npy";
    const uint32_t offset = uint32_t(out.size());
    put(out, 0x04034b50, 4), put(out, 45, 2), put(out, 0, 2), put(out, compressed ? 8 : 0, 2), put(out, 0, 4), put(out, crc, 4);
    put(out, 0xFFFFFFFFu, 4), put(out, 0xFFFFFFFFu, 4), put(out, name.size(), 2), put(out, 20, 2);
    out.insert(out.end(), name.begin(), name.end());
    put(out, 1, 2), put(out, 16, 2), put(out, npy.size(), 8), put(out, body.size(), 8);
    out.insert(out.end(), body.begin(), body.end());
    put(cd, 0x02014b50, 4), put(cd, 45, 2), put(cd, 45, 2), put(cd, 0, 2), put(cd, compressed ? 8 : 0, 2), put(cd, 0, 4), put(cd, crc, 4);
    put(cd, body.size(), 4), put(cd, npy.size(), 4), put(cd, name.size(), 2), put(cd, 0, 2), put(cd, 0, 2), put(cd, 0, 2), put(cd, 0, 2);
    put(cd, 0, 4), put(cd, offset, 4);
    cd.insert(cd.end(), name.begin(), name.end());
    ++count;
  }
  const uint32_t cd_at = uint32_t(out.size());
  out.insert(out.end(), cd.begin(), cd.end());
  put(out, 0x06054b50, 4), put(out, 0, 2), put(out, 0, 2), put(out, count, 2), put(out, count, 2), put(out, cd.size(), 4), put(out, cd_at, 4), put(out, 0, 2);
  return out;
}

std::vector<synth::NpyArray> labels_arrays(std::vector<uint8_t>& sem) {
  const int64_t n = 200 * 200 * 16;
  sem.assign(size_t(n), 17);
  std::vector<uint8_t> ml(size_t(n), 0), mc(size_t(n), 0);
  for (int64_t i = 0; i < 200; ++i)
    for (int64_t j = 0; j < 200; ++j) {
      sem[size_t((i * 200 + j) * 16 + 2)] = 11;                       // road layer at z in [-0.2, 0.2]
      if (i > 120 && i < 130 && j > 90 && j < 100) for (int k = 3; k < 7; ++k) sem[size_t((i * 200 + j) * 16 + k)] = 4;  // a car
      mc[size_t((i * 200 + j) * 16 + 2)] = (i + j) % 3 != 0;
      ml[size_t((i * 200 + j) * 16 + 5)] = 1;
    }
  return {{"semantics", "|u1", {200, 200, 16}, sem}, {"mask_lidar", "|u1", {200, 200, 16}, ml}, {"mask_camera", "|u1", {200, 200, 16}, mc}};
}

fs::path write(const std::string& name, const std::vector<uint8_t>& bytes) {
  const fs::path p = fs::temp_directory_path() / ("vigt_test_occ3d_" + std::to_string(::getpid()) + "_" + name);
  std::ofstream(p, std::ios::binary).write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
  return p;
}

}  // namespace

TEST_CASE("occ3d/reads labels.npz as np.savez and np.savez_compressed write it") {
  std::vector<uint8_t> sem;
  const auto arrays = labels_arrays(sem);
  for (bool compressed : {false, true}) {
    CAPTURE(compressed);
    const auto bytes = numpy_style_npz(arrays, compressed);
    if (compressed) CHECK(bytes.size() < 200000);  // really compressed (1.92 MB raw)
    const fs::path p = write(compressed ? "c.npz" : "s.npz", bytes);
    const data::Occ3DLabels L = data::read_occ3d_labels(p);
    CHECK(L.shape == std::array<int64_t, 3>{200, 200, 16});
    CHECK(L.semantics == sem);
    CHECK(L.mask_camera == arrays[2].data);
    CHECK(L.mask_lidar == arrays[1].data);
    CHECK(L.ground_height.empty());
    fs::remove(p);
  }
  // vigt-synth's own writer (stored, no zip64) with the extra ground_height array.
  auto with_h = arrays;
  synth::NpyArray h{"ground_height", "<f4", {200, 200}, std::vector<uint8_t>(200 * 200 * 4)};
  const float z = 0.125f;
  for (size_t i = 0; i < 200 * 200; ++i) std::memcpy(&h.data[4 * i], &z, 4);
  with_h.push_back(h);
  const fs::path p = write("synth.npz", synth::npz_bytes(with_h));
  const data::Occ3DLabels L = data::read_occ3d_labels(p);
  REQUIRE(L.ground_height.size() == 200 * 200);
  CHECK(L.ground_height[777] == 0.125f);
  fs::remove(p);
}

TEST_CASE("occ3d/malformed files are rejected with the file named") {
  std::vector<uint8_t> sem;
  auto arrays = labels_arrays(sem);
  auto expect_error = [](const std::vector<uint8_t>& bytes, const std::string& what) {
    const fs::path p = write("bad.npz", bytes);
    try {
      data::read_occ3d_labels(p);
      FAIL("no error for " << what);
    } catch (const data::DataError& e) {
      CHECK(std::string(e.what()).find(p.string()) != std::string::npos);
      CHECK(std::string(e.what()).find(what) != std::string::npos);
    }
    fs::remove(p);
  };
  expect_error({1, 2, 3}, "too small");
  auto missing = arrays;
  missing.pop_back();
  expect_error(synth::npz_bytes(missing), "mask_camera");
  auto wrong = arrays;
  wrong[0].descr = "<f4";
  wrong[0].shape = {200, 200, 4};
  expect_error(synth::npz_bytes(wrong), "dtype");
  auto corrupt = numpy_style_npz(arrays, true);
  corrupt[corrupt.size() / 3] ^= 0x55;  // inside the first deflate stream
  const fs::path p = write("corrupt.npz", corrupt);
  CHECK_THROWS_AS(data::read_occ3d_labels(p), data::DataError);
  fs::remove(p);
}

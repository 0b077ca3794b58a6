// Fuzz target: Occ3D labels.npz / vigt-synth occupancy.npz (a zip of .npy arrays, stored or
// deflated, zip64 extras as numpy writes them). read_occ3d_labels() must return arrays of the sizes
// their shapes give or throw a DataError naming the file.
//
// The first input byte picks what the rest is (mod 3):
//   0  the .npz file itself (fuzzes the zip structure);
//   1  .npy payloads separated by "\n--npy--\n", which the target zips (stored) as semantics,
//      mask_lidar, mask_camera, ground_height, extra with correct CRC-32s;
//   2  the same, deflated.
// Modes 1 and 2 exist because a mutated zip almost never has a valid CRC-32, so the .npy parser and
// the label checks behind the CRC test would otherwise go unfuzzed.
#include <zlib.h>

#include <cstring>
#include <string_view>
#include <vector>

#include "data/data_error.h"
#include "data/occ3d.h"
#include "fuzz/fuzz_util.h"

using namespace vigt;

namespace {

void put(std::vector<uint8_t>& out, uint64_t v, int bytes) {
  for (int i = 0; i < bytes; ++i) out.push_back(uint8_t(v >> (8 * i)));
}

std::vector<uint8_t> deflate_raw(const std::vector<uint8_t>& in) {
  z_stream z{};
  deflateInit2(&z, 6, Z_DEFLATED, -15, 8, Z_DEFAULT_STRATEGY);  // -15: no zlib header, as in zip
  std::vector<uint8_t> out(deflateBound(&z, uLong(in.size())));
  z.next_in = const_cast<Bytef*>(in.data());
  z.avail_in = uInt(in.size());
  z.next_out = out.data();
  z.avail_out = uInt(out.size());
  deflate(&z, Z_FINISH);
  out.resize(z.total_out);
  deflateEnd(&z);
  return out;
}

// A minimal zip (no zip64) of `payloads` under the Occ3D array names.
std::vector<uint8_t> make_zip(const std::vector<std::vector<uint8_t>>& payloads, bool deflated) {
  static const char* kNames[] = {"semantics.npy", "mask_lidar.npy", "mask_camera.npy", "ground_height.npy", "extra.npy"};
  std::vector<uint8_t> out, central;
  for (size_t i = 0; i < payloads.size() && i < 5; ++i) {
    const std::vector<uint8_t>& raw = payloads[i];
    const std::vector<uint8_t> stored = deflated ? deflate_raw(raw) : raw;
    const uint32_t crc = uint32_t(crc32(0, raw.data(), uInt(raw.size())));
    const size_t nlen = std::strlen(kNames[i]);
    const size_t local = out.size();
    put(out, 0x04034b50, 4), put(out, 20, 2), put(out, 0, 2), put(out, deflated ? 8 : 0, 2), put(out, 0, 4);
    put(out, crc, 4), put(out, stored.size(), 4), put(out, raw.size(), 4), put(out, nlen, 2), put(out, 0, 2);
    out.insert(out.end(), kNames[i], kNames[i] + nlen);
    out.insert(out.end(), stored.begin(), stored.end());
    put(central, 0x02014b50, 4), put(central, 20, 2), put(central, 20, 2), put(central, 0, 2), put(central, deflated ? 8 : 0, 2);
    put(central, 0, 4), put(central, crc, 4), put(central, stored.size(), 4), put(central, raw.size(), 4), put(central, nlen, 2);
    put(central, 0, 2), put(central, 0, 2), put(central, 0, 2), put(central, 0, 2), put(central, 0, 4), put(central, local, 4);
    central.insert(central.end(), kNames[i], kNames[i] + nlen);
  }
  const size_t cd = out.size(), entries = std::min<size_t>(payloads.size(), 5);
  out.insert(out.end(), central.begin(), central.end());
  put(out, 0x06054b50, 4), put(out, 0, 2), put(out, 0, 2), put(out, entries, 2), put(out, entries, 2);
  put(out, central.size(), 4), put(out, cd, 4), put(out, 0, 2);
  return out;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return 0;
  static const std::filesystem::path path = fuzz::scratch_dir() / "labels.npz";
  const int mode = data[0] % 3;
  if (mode == 0) {
    fuzz::write_file(path, data + 1, size - 1);
  } else {
    const std::string_view rest(reinterpret_cast<const char*>(data + 1), size - 1), sep("\n--npy--\n");
    std::vector<std::vector<uint8_t>> payloads;
    for (size_t at = 0;;) {
      const size_t next = rest.find(sep, at);
      const std::string_view part = rest.substr(at, next == std::string_view::npos ? std::string_view::npos : next - at);
      payloads.emplace_back(part.begin(), part.end());
      if (next == std::string_view::npos) break;
      at = next + sep.size();
    }
    const std::vector<uint8_t> zip = make_zip(payloads, mode == 2);
    fuzz::write_file(path, zip.data(), zip.size());
  }
  try {
    const data::Occ3DLabels L = data::read_occ3d_labels(path);
    const size_t n = size_t(L.shape[0] * L.shape[1] * L.shape[2]);
    if (L.semantics.size() != n || L.mask_lidar.size() != n || L.mask_camera.size() != n)
      fuzz::broken("read_occ3d_labels: array sizes disagree with the shape");
    if (!L.ground_height.empty() && L.ground_height.size() != size_t(L.shape[0] * L.shape[1]))
      fuzz::broken("read_occ3d_labels: ground_height size disagrees with the shape");
  } catch (const data::DataError& e) {
    fuzz::require_names(e.what(), path.string());
  }
  return 0;
}

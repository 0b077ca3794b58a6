#pragma once
// Minimal NumPy .npz writer and reader: an .npz is a zip archive of .npy files. No Debian library
// writes one from C++ (cnpy is not packaged), so this is ~200 lines: stored (uncompressed) zip
// entries with CRC-32, a central directory and the end record; .npy format version 1.0 headers
// padded so the data starts on a 64-byte boundary (what numpy itself writes). Entries carry a
// fixed 1980-01-01 timestamp, so the same arrays always give the same bytes.
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace vigt::synth {

struct NpyArray {
  std::string name;            // entry name without ".npy", e.g. "semantics"
  std::string descr;           // numpy dtype string: "|u1" (uint8), "<f4" (little-endian float32)
  std::vector<int64_t> shape;  // C order
  std::vector<uint8_t> data;   // raw little-endian bytes, prod(shape) * itemsize
};

// CRC-32 (IEEE 802.3, the zip polynomial) of a byte range.
uint32_t crc32(const uint8_t* data, size_t size, uint32_t crc = 0);

// The .npy bytes of one array (header + data).
std::vector<uint8_t> npy_bytes(const NpyArray& array);
// The .npz bytes of several arrays, in the given order. Throws std::invalid_argument when an
// array's data size does not match its shape and dtype, or a name is empty or repeated.
std::vector<uint8_t> npz_bytes(const std::vector<NpyArray>& arrays);
// Writes npz_bytes(arrays) to `path` (throws DataError naming the file when it cannot).
void write_npz(const std::filesystem::path& path, const std::vector<NpyArray>& arrays);

// Parses an .npz written by npz_bytes or by numpy.savez (stored entries only): walks the local
// file headers, checks each CRC-32, parses each .npy header (descr, fortran_order must be False,
// shape). Throws DataError naming the file and the problem for anything malformed.
std::vector<NpyArray> read_npz(const std::filesystem::path& path);
std::vector<NpyArray> parse_npz(const std::vector<uint8_t>& bytes, const std::string& name);

}  // namespace vigt::synth

#include "data/synth/npz.h"

#include <array>
#include <fstream>
#include <set>
#include <stdexcept>

#include "data/data_error.h"

namespace vigt::synth {
namespace {

void put16(std::vector<uint8_t>& b, uint32_t v) { b.push_back(uint8_t(v)), b.push_back(uint8_t(v >> 8)); }
void put32(std::vector<uint8_t>& b, uint32_t v) { put16(b, v & 0xffff), put16(b, v >> 16); }

constexpr uint32_t kLocalSig = 0x04034b50, kCentralSig = 0x02014b50, kEndSig = 0x06054b50;
constexpr uint16_t kDosDate = (0 << 9) | (1 << 5) | 1;  // 1980-01-01, the zip epoch

// Bytes per element of a numpy descr such as "|u1", "<f4", "<i8".
int64_t itemsize(const std::string& descr) {
  if (descr.size() < 3 || (descr[0] != '|' && descr[0] != '<' && descr[0] != '=')) return -1;
  try {
    return std::stoll(descr.substr(2));
  } catch (...) {
    return -1;
  }
}

int64_t numel(const std::vector<int64_t>& shape) {
  int64_t n = 1;
  for (int64_t s : shape) n *= s;
  return n;
}

}  // namespace

uint32_t crc32(const uint8_t* data, size_t size, uint32_t crc) {
  static const std::array<uint32_t, 256> table = [] {
    std::array<uint32_t, 256> t{};
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      t[i] = c;
    }
    return t;
  }();
  crc = ~crc;
  for (size_t i = 0; i < size; ++i) crc = table[(crc ^ data[i]) & 0xff] ^ (crc >> 8);
  return ~crc;
}

std::vector<uint8_t> npy_bytes(const NpyArray& a) {
  const int64_t item = itemsize(a.descr);
  if (item <= 0) throw std::invalid_argument("npy: unsupported dtype \"" + a.descr + "\" for array " + a.name);
  if (int64_t(a.data.size()) != numel(a.shape) * item)
    throw std::invalid_argument("npy: array " + a.name + " holds " + std::to_string(a.data.size()) + " bytes, its shape needs " +
                                std::to_string(numel(a.shape) * item));
  std::string shape = "(";
  for (size_t i = 0; i < a.shape.size(); ++i) shape += std::to_string(a.shape[i]) + (a.shape.size() == 1 ? "," : (i + 1 < a.shape.size() ? ", " : ""));
  shape += ")";
  std::string header = "{'descr': '" + a.descr + "', 'fortran_order': False, 'shape': " + shape + ", }";
  // magic(6) + version(2) + length(2) + header + '\n' must be a multiple of 64.
  const size_t total = 10 + header.size() + 1;
  header.append((64 - total % 64) % 64, ' ');
  header += '\n';
  std::vector<uint8_t> out = {0x93, 'N', 'U', 'M', 'P', 'Y', 1, 0};
  put16(out, uint32_t(header.size()));
  out.insert(out.end(), header.begin(), header.end());
  out.insert(out.end(), a.data.begin(), a.data.end());
  return out;
}

std::vector<uint8_t> npz_bytes(const std::vector<NpyArray>& arrays) {
  std::vector<uint8_t> out, central;
  std::set<std::string> names;
  for (const NpyArray& a : arrays) {
    if (a.name.empty() || !names.insert(a.name).second)
      throw std::invalid_argument("npz: array name \"" + a.name + "\" is empty or repeated");
    const std::vector<uint8_t> body = npy_bytes(a);
    if (body.size() >= 0xffffffffu || out.size() >= 0xffffffffu) throw std::invalid_argument("npz: over 4 GiB needs zip64");
    const std::string file = a.name + ".npy";
    const uint32_t crc = crc32(body.data(), body.size());
    const uint32_t offset = uint32_t(out.size());
    put32(out, kLocalSig), put16(out, 20), put16(out, 0), put16(out, 0), put16(out, 0), put16(out, kDosDate);
    put32(out, crc), put32(out, uint32_t(body.size())), put32(out, uint32_t(body.size()));
    put16(out, uint32_t(file.size())), put16(out, 0);
    out.insert(out.end(), file.begin(), file.end());
    out.insert(out.end(), body.begin(), body.end());
    put32(central, kCentralSig), put16(central, 20), put16(central, 20), put16(central, 0), put16(central, 0);
    put16(central, 0), put16(central, kDosDate), put32(central, crc), put32(central, uint32_t(body.size()));
    put32(central, uint32_t(body.size())), put16(central, uint32_t(file.size())), put16(central, 0), put16(central, 0);
    put16(central, 0), put16(central, 0), put32(central, 0), put32(central, offset);
    central.insert(central.end(), file.begin(), file.end());
  }
  const uint32_t cd_offset = uint32_t(out.size());
  out.insert(out.end(), central.begin(), central.end());
  put32(out, kEndSig), put16(out, 0), put16(out, 0), put16(out, uint32_t(arrays.size())), put16(out, uint32_t(arrays.size()));
  put32(out, uint32_t(central.size())), put32(out, cd_offset), put16(out, 0);
  return out;
}

void write_npz(const std::filesystem::path& path, const std::vector<NpyArray>& arrays) {
  const std::vector<uint8_t> bytes = npz_bytes(arrays);
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  if (!f || !f.write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size())))
    throw data::DataError(path.string(), "cannot write the .npz file");
}

std::vector<NpyArray> parse_npz(const std::vector<uint8_t>& b, const std::string& name) {
  auto u16 = [&](size_t at) -> uint32_t {
    if (at + 2 > b.size()) throw data::DataError(name, "truncated zip archive");
    return uint32_t(b[at]) | uint32_t(b[at + 1]) << 8;
  };
  auto u32 = [&](size_t at) -> uint32_t { return u16(at) | u16(at + 2) << 16; };
  std::vector<NpyArray> arrays;
  size_t at = 0;
  while (at + 4 <= b.size() && u32(at) == kLocalSig) {
    const uint32_t flags = u16(at + 6), method = u16(at + 8), crc = u32(at + 14), csize = u32(at + 18), usize = u32(at + 22);
    const uint32_t name_len = u16(at + 26), extra_len = u16(at + 28);
    if (at + 30 + name_len > b.size()) throw data::DataError(name, "truncated zip entry name");
    const std::string entry(b.begin() + long(at + 30), b.begin() + long(at + 30 + name_len));
    if (method != 0) throw data::DataError(name, "entry " + entry + " is compressed (method " + std::to_string(method) + "); only stored entries are read");
    if (flags & 8) throw data::DataError(name, "entry " + entry + " uses a data descriptor; not supported");
    if (csize != usize) throw data::DataError(name, "entry " + entry + " has different stored and uncompressed sizes");
    const size_t data_at = at + 30 + name_len + extra_len;
    if (data_at + csize > b.size()) throw data::DataError(name, "entry " + entry + " is truncated");
    if (crc32(b.data() + data_at, csize) != crc) throw data::DataError(name, "entry " + entry + " fails its CRC-32 check");
    if (entry.size() < 5 || entry.substr(entry.size() - 4) != ".npy") throw data::DataError(name, "entry " + entry + " is not a .npy file");
    // .npy: magic, version, header length, header dict.
    const uint8_t* p = b.data() + data_at;
    static const uint8_t kMagic[6] = {0x93, 'N', 'U', 'M', 'P', 'Y'};
    if (csize < 10 || !std::equal(kMagic, kMagic + 6, p)) throw data::DataError(name, entry + ": bad .npy magic");
    const int major = p[6];
    size_t hlen, hstart;
    if (major == 1) hlen = size_t(p[8]) | size_t(p[9]) << 8, hstart = 10;
    else if (major == 2 || major == 3) hlen = size_t(p[8]) | size_t(p[9]) << 8 | size_t(p[10]) << 16 | size_t(p[11]) << 24, hstart = 12;
    else throw data::DataError(name, entry + ": unknown .npy version " + std::to_string(major));
    if (hstart + hlen > csize) throw data::DataError(name, entry + ": .npy header runs past the entry");
    const std::string h(reinterpret_cast<const char*>(p + hstart), hlen);
    NpyArray a;
    a.name = entry.substr(0, entry.size() - 4);
    auto field = [&](const std::string& key) -> size_t {
      const size_t k = h.find("'" + key + "'");
      if (k == std::string::npos) throw data::DataError(name, entry + ": .npy header lacks '" + key + "'");
      const size_t colon = h.find(':', k);
      if (colon == std::string::npos) throw data::DataError(name, entry + ": malformed .npy header");
      return h.find_first_not_of(' ', colon + 1);
    };
    size_t d = field("descr");
    if (d == std::string::npos || h[d] != '\'') throw data::DataError(name, entry + ": malformed descr");
    const size_t d_end = h.find('\'', d + 1);
    if (d_end == std::string::npos) throw data::DataError(name, entry + ": malformed descr");
    a.descr = h.substr(d + 1, d_end - d - 1);
    const size_t f = field("fortran_order");
    if (h.compare(f, 5, "False") != 0) throw data::DataError(name, entry + ": fortran_order arrays are not supported");
    size_t s = field("shape");
    if (s == std::string::npos || h[s] != '(') throw data::DataError(name, entry + ": malformed shape");
    const size_t s_end = h.find(')', s);
    if (s_end == std::string::npos) throw data::DataError(name, entry + ": malformed shape");
    std::string dims = h.substr(s + 1, s_end - s - 1);
    size_t q = 0;
    while (q < dims.size()) {
      const size_t comma = dims.find(',', q);
      const std::string tok = dims.substr(q, comma == std::string::npos ? std::string::npos : comma - q);
      if (tok.find_first_not_of(' ') != std::string::npos) {
        try {
          a.shape.push_back(std::stoll(tok));
        } catch (...) {
          throw data::DataError(name, entry + ": malformed shape entry \"" + tok + "\"");
        }
      }
      if (comma == std::string::npos) break;
      q = comma + 1;
    }
    const int64_t item = itemsize(a.descr);
    if (item <= 0) throw data::DataError(name, entry + ": unsupported dtype " + a.descr);
    const size_t body = csize - hstart - hlen;
    if (int64_t(body) != numel(a.shape) * item)
      throw data::DataError(name, entry + ": " + std::to_string(body) + " data bytes, shape and dtype need " + std::to_string(numel(a.shape) * item));
    a.data.assign(p + hstart + hlen, p + csize);
    arrays.push_back(std::move(a));
    at = data_at + csize;
  }
  if (arrays.empty()) throw data::DataError(name, "not a zip archive with .npy entries");
  if (at + 4 > b.size() || (u32(at) != kCentralSig && u32(at) != kEndSig))
    throw data::DataError(name, "zip entries are not followed by a central directory");
  return arrays;
}

std::vector<NpyArray> read_npz(const std::filesystem::path& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw data::DataError(path.string(), "cannot open the .npz file");
  std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  return parse_npz(bytes, path.string());
}

}  // namespace vigt::synth

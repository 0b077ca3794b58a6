#include "data/occ3d.h"

#include <stb/stb_image.h>

#include <algorithm>
#include <charconv>
#include <climits>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iterator>

#include "data/data_error.h"

namespace vigt::data {

namespace {

uint32_t crc32_of(const uint8_t* p, size_t n) {
  static uint32_t table[256];
  static const bool init = [] {
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = c & 1 ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      table[i] = c;
    }
    return true;
  }();
  (void)init;
  uint32_t c = 0xFFFFFFFFu;
  for (size_t i = 0; i < n; ++i) c = table[(c ^ p[i]) & 0xFF] ^ (c >> 8);
  return c ^ 0xFFFFFFFFu;
}

uint64_t rd(const std::vector<uint8_t>& b, size_t at, int bytes, const std::string& name) {
  // Written so that no offset read from the file can overflow the bound (at + bytes could wrap).
  if (at > b.size() || size_t(bytes) > b.size() - at) throw DataError(name, "truncated zip structure");
  uint64_t v = 0;
  for (int i = bytes - 1; i >= 0; --i) v = (v << 8) | b[at + size_t(i)];
  return v;
}

// An entry name as messages show it: bytes outside printable ASCII as \xNN (a NUL would end the
// message early, a newline would split it).
std::string printable(const std::string& s) {
  std::string out;
  for (const char ch : s) {
    const auto c = static_cast<unsigned char>(ch);
    if (c >= 0x20 && c < 0x7F) {
      out += ch;
    } else {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\x%02X", c);
      out += buf;
    }
  }
  return out;
}

NpyEntry parse_npy(const uint8_t* p, size_t n, const std::string& name, const std::string& entry) {
  const std::string where = name + " [" + entry + "]";
  if (n < 10 || std::memcmp(p, "\x93NUMPY", 6) != 0) throw DataError(where, "not a .npy array (bad magic)");
  const int major = p[6];
  size_t hlen, hstart;
  if (major == 1) hlen = size_t(p[8]) | size_t(p[9]) << 8, hstart = 10;
  else if (major == 2 || major == 3) {
    if (n < 12) throw DataError(where, "truncated .npy header");
    hlen = size_t(p[8]) | size_t(p[9]) << 8 | size_t(p[10]) << 16 | size_t(p[11]) << 24, hstart = 12;
  } else throw DataError(where, "unsupported .npy version " + std::to_string(major));
  if (hstart + hlen > n) throw DataError(where, "truncated .npy header");
  const std::string h(reinterpret_cast<const char*>(p + hstart), hlen);
  auto value_of = [&](const std::string& key) {
    const size_t k = h.find("'" + key + "'");
    if (k == std::string::npos) throw DataError(where, ".npy header lacks '" + key + "'");
    size_t v = h.find(':', k);
    if (v == std::string::npos) throw DataError(where, "malformed .npy header");
    ++v;
    while (v < h.size() && h[v] == ' ') ++v;
    return v;
  };
  NpyEntry e;
  size_t v = value_of("descr");
  const char q = h[v];
  const size_t q2 = h.find(q, v + 1);
  if ((q != '\'' && q != '"') || q2 == std::string::npos) throw DataError(where, "malformed descr");
  e.descr = h.substr(v + 1, q2 - v - 1);
  v = value_of("fortran_order");
  if (h.compare(v, 5, "False") != 0) throw DataError(where, "Fortran-order arrays are not supported");
  v = value_of("shape");
  if (h[v] != '(') throw DataError(where, "malformed shape");
  const size_t close = h.find(')', v);
  if (close == std::string::npos) throw DataError(where, "malformed shape");
  std::string dims = h.substr(v + 1, close - v - 1);
  size_t pos = 0;
  while (pos < dims.size()) {
    while (pos < dims.size() && (dims[pos] == ' ' || dims[pos] == ',')) ++pos;
    if (pos >= dims.size()) break;
    size_t end = pos;
    while (end < dims.size() && dims[end] >= '0' && dims[end] <= '9') ++end;
    if (end == pos) throw DataError(where, "malformed shape '" + dims + "'");
    int64_t d = 0;
    if (std::from_chars(dims.data() + pos, dims.data() + end, d).ec != std::errc())
      throw DataError(where, "shape '" + dims + "' has a dimension too large for 64 bits");
    e.shape.push_back(d);
    pos = end;
  }
  // descr is <byte order><kind><item size>, e.g. "<f4", "|u1".
  int64_t item = 0;
  if (e.descr.size() < 3 || std::from_chars(e.descr.data() + 2, e.descr.data() + e.descr.size(), item).ptr != e.descr.data() + e.descr.size() ||
      item < 1 || item > 16)
    throw DataError(where, "unsupported dtype '" + e.descr + "'");
  if (e.descr[0] == '>' && item > 1) throw DataError(where, "big-endian arrays are not supported");
  // The byte count in 64 bits without overflow: a hostile shape must not wrap around to the data size.
  uint64_t bytes = uint64_t(item);
  for (int64_t d : e.shape)
    if (__builtin_mul_overflow(bytes, uint64_t(d), &bytes))
      throw DataError(where, "shape " + dims + " of '" + e.descr + "' needs more bytes than 64 bits can count");
  const size_t data_at = hstart + hlen;
  if (uint64_t(n - data_at) != bytes)
    throw DataError(where, "data holds " + std::to_string(n - data_at) + " bytes, the shape needs " + std::to_string(bytes));
  e.bytes.assign(p + data_at, p + n);
  return e;
}

}  // namespace

std::map<std::string, NpyEntry> parse_npz_entries(const std::vector<uint8_t>& b, const std::string& name) {
  // End of central directory: the last "PK\5\6" within the final 64 KiB + 22 bytes.
  if (b.size() < 22) throw DataError(name, "too small to be an .npz (zip) file");
  size_t eocd = std::string::npos;
  for (size_t i = b.size() - 22 + 1; i-- > 0 && b.size() - i <= 65557;)
    if (b[i] == 'P' && b[i + 1] == 'K' && b[i + 2] == 5 && b[i + 3] == 6) { eocd = i; break; }
  if (eocd == std::string::npos) throw DataError(name, "not a zip archive (no end-of-central-directory record)");
  const uint64_t entries = rd(b, eocd + 10, 2, name);
  size_t cd = size_t(rd(b, eocd + 16, 4, name));
  std::map<std::string, NpyEntry> out;
  for (uint64_t e = 0; e < entries; ++e) {
    if (rd(b, cd, 4, name) != 0x02014b50) throw DataError(name, "corrupt central directory");
    const uint64_t method = rd(b, cd + 10, 2, name), crc = rd(b, cd + 16, 4, name);
    uint64_t csize = rd(b, cd + 20, 4, name), usize = rd(b, cd + 24, 4, name);
    const size_t nlen = size_t(rd(b, cd + 28, 2, name)), xlen = size_t(rd(b, cd + 30, 2, name)), clen = size_t(rd(b, cd + 32, 2, name));
    uint64_t local = rd(b, cd + 42, 4, name);
    if (cd + 46 + nlen > b.size()) throw DataError(name, "corrupt central directory");
    const std::string raw_name(reinterpret_cast<const char*>(&b[cd + 46]), nlen), fname = printable(raw_name);
    // zip64 extra (id 1): the 8-byte values of the fields saturated at 0xFFFFFFFF, in order.
    for (size_t x = cd + 46 + nlen; x + 4 <= cd + 46 + nlen + xlen;) {
      const uint64_t id = rd(b, x, 2, name), sz = rd(b, x + 2, 2, name);
      if (id == 1) {
        size_t f = x + 4;
        if (usize == 0xFFFFFFFFu) usize = rd(b, f, 8, name), f += 8;
        if (csize == 0xFFFFFFFFu) csize = rd(b, f, 8, name), f += 8;
        if (local == 0xFFFFFFFFu) local = rd(b, f, 8, name), f += 8;
      }
      x += 4 + size_t(sz);
    }
    cd += 46 + nlen + xlen + clen;
    if (rd(b, size_t(local), 4, name) != 0x04034b50) throw DataError(name, "entry '" + fname + "': bad local header");
    const size_t data = size_t(local) + 30 + size_t(rd(b, size_t(local) + 26, 2, name)) + size_t(rd(b, size_t(local) + 28, 2, name));
    if (data > b.size() || csize > b.size() - data) throw DataError(name, "entry '" + fname + "' is truncated");
    std::vector<uint8_t> raw;
    if (method == 0) {
      raw.assign(b.begin() + std::ptrdiff_t(data), b.begin() + std::ptrdiff_t(data + csize));
    } else if (method == 8) {
      // Deflate expands at most 1032:1, so a larger claimed size is a corrupt (or hostile) header:
      // refusing it saves allocating gigabytes for it. stb's inflater takes int sizes.
      if (usize > csize * 1032 + 64 || usize > uint64_t(INT32_MAX))
        throw DataError(name, "entry '" + fname + "' claims " + std::to_string(usize) + " bytes uncompressed from " + std::to_string(csize) +
                                  " compressed, more than deflate can produce (or than 2 GiB)");
      raw.resize(size_t(usize));
      // stb's inflater reads ahead a few bytes past the end of a stream, and fails when they are
      // missing (a short raw deflate stream, with no zlib trailer after it, ends exactly there): it
      // gets the bytes that follow the entry in the file too (at least the 22-byte end record).
      const uint64_t avail = std::min<uint64_t>(csize + 16, b.size() - data);
      const int got = stbi_zlib_decode_noheader_buffer(reinterpret_cast<char*>(raw.data()), int(usize),
                                                        reinterpret_cast<const char*>(&b[data]), int(avail));
      if (got != int64_t(usize)) throw DataError(name, "entry '" + fname + "': deflate stream is corrupt");
    } else {
      throw DataError(name, "entry '" + fname + "': unsupported compression method " + std::to_string(method));
    }
    if (crc32_of(raw.data(), raw.size()) != crc) throw DataError(name, "entry '" + fname + "': CRC-32 mismatch");
    std::string key = raw_name;
    if (key.size() > 4 && key.compare(key.size() - 4, 4, ".npy") == 0) key.resize(key.size() - 4);
    out[key] = parse_npy(raw.data(), raw.size(), name, fname);
  }
  return out;
}

std::map<std::string, NpyEntry> read_npz_entries(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw DataError(path.string(), "cannot open");
  std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  return parse_npz_entries(bytes, path.string());
}

Occ3DLabels read_occ3d_labels(const std::filesystem::path& path) {
  const std::string name = path.string();
  auto arrays = read_npz_entries(path);
  Occ3DLabels L;
  bool first = true;
  for (auto [key, dst] : {std::pair{"semantics", &L.semantics}, std::pair{"mask_lidar", &L.mask_lidar}, std::pair{"mask_camera", &L.mask_camera}}) {
    auto it = arrays.find(key);
    if (it == arrays.end()) throw DataError(name, std::string("no '") + key + "' array (an Occ3D labels.npz has semantics, mask_lidar, mask_camera)");
    const NpyEntry& e = it->second;
    if (e.descr != "|u1" && e.descr != "<u1" && e.descr != "u1" && !(e.descr == "|b1" && std::string(key) != "semantics"))
      throw DataError(name, std::string("'") + key + "' has dtype " + e.descr + ", expected uint8 (|u1)");
    if (e.shape.size() != 3) throw DataError(name, std::string("'") + key + "' is not 3-D");
    const std::array<int64_t, 3> s{e.shape[0], e.shape[1], e.shape[2]};
    if (first) L.shape = s, first = false;
    else if (s != L.shape) throw DataError(name, std::string("'") + key + "' shape differs from semantics'");
    *dst = e.bytes;
  }
  if (auto it = arrays.find("ground_height"); it != arrays.end()) {
    const NpyEntry& e = it->second;
    if (e.descr != "<f4" || e.shape.size() != 2 || e.shape[0] != L.shape[0] || e.shape[1] != L.shape[1])
      throw DataError(name, "'ground_height' must be float32 [X, Y] matching semantics");
    L.ground_height.resize(e.bytes.size() / 4);
    std::memcpy(L.ground_height.data(), e.bytes.data(), e.bytes.size());
  }
  return L;
}

}  // namespace vigt::data

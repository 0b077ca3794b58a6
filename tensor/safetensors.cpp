#include "tensor/safetensors.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <bit>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <set>
#include <tuple>

#include "tensor/mapped_file.h"

namespace vigt {

// The data section is raw little-endian bytes that we hand out as-is.
static_assert(std::endian::native == std::endian::little, "safetensors.cpp assumes a little-endian host");

namespace {

// The reference implementation's MAX_HEADER_SIZE: a larger length means a corrupt or hostile file,
// and refusing it up front avoids parsing (or allocating for) a gigabyte of "JSON".
constexpr uint64_t kMaxHeaderBytes = 100'000'000;
constexpr const char* kMetadataKey = "__metadata__";

[[noreturn]] void fail(const std::string& path, const std::string& problem) {
  throw SafetensorsError("safetensors: " + path + ": " + problem);
}

const char* disk_name(DType t) {
  switch (t) {
    case DType::f32: return "F32";
    case DType::f64: return "F64";
    case DType::f16: return "F16";
    case DType::bf16: return "BF16";
    case DType::i32: return "I32";
    case DType::i64: return "I64";
    case DType::u8: return "U8";
  }
  return "?";
}

bool parse_disk_dtype(const std::string& s, DType& out) {
  static const std::pair<const char*, DType> table[] = {{"F32", DType::f32}, {"F64", DType::f64}, {"F16", DType::f16},
                                                         {"BF16", DType::bf16}, {"I32", DType::i32}, {"I64", DType::i64},
                                                         {"U8", DType::u8}};
  for (const auto& [name, t] : table)
    if (s == name) {
      out = t;
      return true;
    }
  return false;
}

// A JSON value that is a non-negative integer (nlohmann stores those as unsigned; negative ones as
// signed, fractions as float, so this rejects all three).
bool as_u64(const nlohmann::json& v, uint64_t& out) {
  if (!v.is_number_unsigned()) return false;
  out = v.get<uint64_t>();
  return true;
}

// Validates one header entry (not __metadata__) into `e`; everything but the offsets' place in the
// data section, which needs all entries (see open()).
SafetensorsFile::Entry parse_entry(const std::string& path, const std::string& name, const nlohmann::json& j,
                                   uint64_t data_bytes) {
  const std::string where = "tensor '" + name + "': ";
  if (!j.is_object()) fail(path, where + "header entry is a JSON " + j.type_name() + ", expected an object");
  for (const char* field : {"dtype", "shape", "data_offsets"})
    if (!j.contains(field)) fail(path, where + "header entry has no \"" + field + "\"");
  SafetensorsFile::Entry e;
  e.name = name;

  const auto& jd = j["dtype"];
  if (!jd.is_string()) fail(path, where + "\"dtype\" is a JSON " + jd.type_name() + ", expected a string");
  if (!parse_disk_dtype(jd.get<std::string>(), e.dtype))
    fail(path, where + "dtype \"" + jd.get<std::string>() + "\" is not supported (F32, F64, F16, BF16, I32, I64, U8)");

  const auto& js = j["shape"];
  if (!js.is_array()) fail(path, where + "\"shape\" is a JSON " + js.type_name() + ", expected an array");
  // numel * element size must fit in int64 (our Shape and offsets) and so in size_t.
  uint64_t nbytes = dtype_size(e.dtype);
  for (const auto& d : js) {
    uint64_t v;
    if (!as_u64(d, v)) fail(path, where + "shape " + js.dump() + " has an entry that is not a non-negative integer");
    if (v > uint64_t(INT64_MAX) || __builtin_mul_overflow(nbytes, v, &nbytes) || nbytes > uint64_t(INT64_MAX))
      fail(path, where + "shape " + js.dump() + " overflows (its byte size does not fit in 63 bits)");
    e.shape.push_back(int64_t(v));
  }

  const auto& jo = j["data_offsets"];
  if (!jo.is_array() || jo.size() != 2 || !as_u64(jo[0], e.begin) || !as_u64(jo[1], e.end))
    fail(path, where + "\"data_offsets\" is " + jo.dump() + ", expected [begin, end] of two non-negative integers");
  if (e.end < e.begin) fail(path, where + "data_offsets " + jo.dump() + " end before they begin");
  if (e.end - e.begin != nbytes)
    fail(path, where + "data_offsets " + jo.dump() + " hold " + std::to_string(e.end - e.begin) + " bytes, but shape " +
                   shape_str(e.shape) + " of " + disk_name(e.dtype) + " needs " + std::to_string(nbytes));
  if (e.end > data_bytes)
    fail(path, where + "data_offsets " + jo.dump() + " run past the data section (" + std::to_string(data_bytes) + " bytes)");
  return e;
}

std::string offsets_str(const SafetensorsFile::Entry& e) {
  // Appended piecewise: GCC 12 warns falsely (-Wrestrict, bug 105329) on "literal" + std::string.
  std::string s = "[";
  s += std::to_string(e.begin);
  s += ", ";
  s += std::to_string(e.end);
  s += ")";
  return s;
}

}  // namespace

// Checks, in order (each a SafetensorsError naming the file): at least 8 bytes; header length at
// most 100 MB and within the file; header valid JSON and an object; no duplicate names (JSON
// parsers keep the last silently, so they are caught while parsing); "__metadata__" a string ->
// string map; per tensor: an object with "dtype" (a supported string), "shape" (non-negative
// integers whose byte size fits in 63 bits) and "data_offsets" ([begin, end], end - begin =
// numel * dtype size, end within the data section); then, over all tensors sorted by offset, no
// overlaps and no holes: the data section must be covered exactly, as the reference huggingface
// implementation demands (safetensors/src/tensor.rs, Metadata::validate: each tensor must start
// where the previous one ended, else InvalidOffset; and read_metadata: the last end must be the end
// of the file, else MetadataIncompleteBuffer).
SafetensorsFile SafetensorsFile::open(const std::string& path) {
  SafetensorsFile f;
  f.path_ = path;
  try {
    f.map_ = MappedFile::open(path);
  } catch (const std::runtime_error& e) {
    fail(path, std::string("cannot read the file (") + e.what() + ")");
  }
  const uint64_t file_bytes = f.map_->size();
  if (file_bytes < 8)
    fail(path, "file is " + std::to_string(file_bytes) + " bytes, shorter than the 8-byte header length");
  uint64_t header_bytes;
  std::memcpy(&header_bytes, f.map_->data(), 8);
  if (header_bytes > kMaxHeaderBytes)
    fail(path, "header length " + std::to_string(header_bytes) + " is absurd (more than " + std::to_string(kMaxHeaderBytes) +
                   " bytes): not a safetensors file, or a corrupt one");
  if (header_bytes > file_bytes - 8)
    fail(path, "header length " + std::to_string(header_bytes) + " runs past the end of the file (" +
                   std::to_string(file_bytes) + " bytes)");
  f.data_start_ = size_t(8 + header_bytes);
  const uint64_t data_bytes = file_bytes - f.data_start_;

  const char* text = reinterpret_cast<const char*>(f.map_->data() + 8);
  std::set<std::string> seen;
  std::string duplicate;
  nlohmann::json header;
  try {
    // Depth 1 keys are the tensor names (and __metadata__); record the first repeated one.
    header = nlohmann::json::parse(text, text + header_bytes,
                                   [&](int depth, nlohmann::json::parse_event_t event, nlohmann::json& parsed) {
                                     if (depth == 1 && event == nlohmann::json::parse_event_t::key && duplicate.empty() &&
                                         !seen.insert(parsed.get<std::string>()).second)
                                       duplicate = parsed.get<std::string>();
                                     return true;
                                   });
  } catch (const nlohmann::json::exception& e) {
    fail(path, std::string("header is not valid JSON: ") + e.what());
  }
  if (!header.is_object()) fail(path, std::string("header is a JSON ") + header.type_name() + ", expected an object");
  if (!duplicate.empty()) fail(path, "duplicate tensor name '" + duplicate + "' in the header");

  for (const auto& [name, value] : header.items()) {
    if (name == kMetadataKey) {
      if (!value.is_object()) fail(path, std::string("\"__metadata__\" is a JSON ") + value.type_name() + ", expected an object");
      for (const auto& [k, v] : value.items()) {
        if (!v.is_string()) fail(path, "\"__metadata__\" entry '" + k + "' is a JSON " + v.type_name() + ", expected a string");
        f.metadata_[k] = v.get<std::string>();
      }
      continue;
    }
    f.entries_.push_back(parse_entry(path, name, value, data_bytes));
  }

  // (begin, end) order puts empty tensors before a tensor starting at the same offset, so they
  // count as touching it, not overlapping it.
  std::sort(f.entries_.begin(), f.entries_.end(),
            [](const Entry& a, const Entry& b) { return std::tie(a.begin, a.end, a.name) < std::tie(b.begin, b.end, b.name); });
  uint64_t covered = 0;
  for (size_t i = 0; i < f.entries_.size(); ++i) {
    const Entry& e = f.entries_[i];
    if (e.begin < covered)
      fail(path, "tensors '" + f.entries_[i - 1].name + "' " + offsets_str(f.entries_[i - 1]) + " and '" + e.name + "' " +
                     offsets_str(e) + " overlap");
    if (e.begin > covered)
      fail(path, "bytes [" + std::to_string(covered) + ", " + std::to_string(e.begin) + ") of the data section, before tensor '" +
                     e.name + "', belong to no tensor (holes are invalid, as in the reference implementation)");
    covered = e.end;
    f.index_[e.name] = i;
  }
  if (covered != data_bytes)
    fail(path, "bytes [" + std::to_string(covered) + ", " + std::to_string(data_bytes) +
                   ") at the end of the data section belong to no tensor (the data section must be covered exactly, as in the "
                   "reference implementation)");
  return f;
}

std::vector<std::string> SafetensorsFile::names() const {
  std::vector<std::string> out;
  out.reserve(entries_.size());
  for (const Entry& e : entries_) out.push_back(e.name);
  return out;
}

bool SafetensorsFile::contains(const std::string& name) const { return index_.count(name) != 0; }

const SafetensorsFile::Entry& SafetensorsFile::entry(const std::string& name) const {
  auto it = index_.find(name);
  if (it == index_.end()) fail(path_, "no tensor named '" + name + "'");
  return entries_[it->second];
}

DType SafetensorsFile::dtype(const std::string& name) const { return entry(name).dtype; }
Shape SafetensorsFile::shape(const std::string& name) const { return entry(name).shape; }
const std::map<std::string, std::string>& SafetensorsFile::metadata() const { return metadata_; }

Tensor SafetensorsFile::get(const std::string& name) const {
  const Entry& e = entry(name);
  const uint8_t* p = map_->data() + data_start_ + e.begin;
  const size_t nbytes = size_t(e.end - e.begin);
  if (reinterpret_cast<uintptr_t>(p) % dtype_size(e.dtype) != 0) {
    // The header length is not a multiple of the element size (writers other than the reference
    // one may do that): reading a misaligned float is undefined behaviour, so copy.
    Tensor t = empty(e.shape, e.dtype);
    std::memcpy(t.raw_data(), p, nbytes);
    return t;
  }
  auto impl = std::make_shared<TensorImpl>();
  // The deleter owns a reference to the map: the map lives as long as any view of it. The
  // const_cast is the documented contract that these tensors are never written (PROT_READ).
  std::shared_ptr<const MappedFile> keep = map_;
  impl->storage = Storage::wrap(const_cast<uint8_t*>(p), nbytes, Device::cpu, [keep](void*, size_t) { (void)keep; });
  impl->shape = e.shape;
  impl->strides = contiguous_strides(e.shape);
  impl->dtype = e.dtype;
  return Tensor(std::move(impl));
}

std::map<std::string, Tensor> load_safetensors(const std::string& path) {
  const SafetensorsFile f = SafetensorsFile::open(path);
  std::map<std::string, Tensor> out;
  for (const auto& name : f.names()) out.emplace(name, f.get(name));
  return out;
}

// --- writing -------------------------------------------------------------------------------------

namespace {

// Unlinks the temp file unless commit() was reached, so no error path leaves it behind.
struct TempFile {
  std::string path;
  int fd = -1;
  bool committed = false;
  ~TempFile() {
    if (fd >= 0) ::close(fd);
    if (!committed && !path.empty()) ::unlink(path.c_str());
  }
};

[[noreturn]] void fail_errno(const std::string& path, const std::string& what, int err) {
  fail(path, what + ": " + std::strerror(err) + " (any previous file at this path is unchanged)");
}

void write_all(const std::string& path, int fd, const void* data, size_t n) {
  const char* p = static_cast<const char*>(data);
  while (n > 0) {
    // Linux writes at most ~2 GiB per call; the loop also handles short writes and EINTR.
    const ssize_t w = ::write(fd, p, std::min<size_t>(n, size_t(1) << 30));
    if (w < 0) {
      if (errno == EINTR) continue;
      fail_errno(path, "write failed", errno);
    }
    if (w == 0) fail_errno(path, "write made no progress", EIO);
    p += w;
    n -= size_t(w);
  }
}

}  // namespace

void save_safetensors(const std::string& path, const std::vector<std::pair<std::string, Tensor>>& tensors,
                      const std::map<std::string, std::string>& metadata) {
  // Host-side contiguous copies only where needed; the originals otherwise.
  struct Item {
    const std::string* name;
    Tensor data;
  };
  std::vector<Item> items;
  items.reserve(tensors.size());
  std::set<std::string> names;
  for (const auto& [name, t] : tensors) {
    if (name.empty()) fail(path, "a tensor has an empty name");
    if (name == kMetadataKey) fail(path, "a tensor may not be named \"__metadata__\"");
    if (!names.insert(name).second) fail(path, "duplicate tensor name '" + name + "'");
    if (!t.defined()) fail(path, "tensor '" + name + "' is undefined");
    Tensor host = t.device() == Device::cpu ? t : to_device(t, Device::cpu);
    items.push_back({&name, contiguous_copy(host)});
  }
  // The reference writer's order (safetensors/src/tensor.rs, prepare): larger elements first, then
  // by name. With the header padded to 8 bytes every tensor then starts aligned to its dtype, and
  // the order depends only on the names, so the same tensors always give the same bytes.
  std::sort(items.begin(), items.end(), [](const Item& a, const Item& b) {
    const size_t sa = a.data.element_size(), sb = b.data.element_size();
    return sa != sb ? sa > sb : *a.name < *b.name;
  });

  nlohmann::ordered_json header = nlohmann::ordered_json::object();
  if (!metadata.empty()) {
    nlohmann::ordered_json m = nlohmann::ordered_json::object();
    for (const auto& [k, v] : metadata) m[k] = v;
    header[kMetadataKey] = std::move(m);
  }
  uint64_t offset = 0;
  for (const Item& it : items) {
    const uint64_t nbytes = uint64_t(it.data.numel()) * it.data.element_size();
    nlohmann::ordered_json e = nlohmann::ordered_json::object();
    e["dtype"] = disk_name(it.data.dtype());
    e["shape"] = it.data.shape();
    e["data_offsets"] = {offset, offset + nbytes};
    header[*it.name] = std::move(e);
    offset += nbytes;
  }
  std::string text;
  try {
    text = header.dump();
  } catch (const nlohmann::json::exception& e) {  // e.g. a name that is not valid UTF-8
    fail(path, std::string("cannot encode the header: ") + e.what());
  }
  text.append((8 - text.size() % 8) % 8, ' ');
  const uint64_t header_len = text.size();

  namespace fs = std::filesystem;
  const fs::path target(path);
  const fs::path dir = target.has_parent_path() ? target.parent_path() : fs::path(".");
  // Unique within the process (counter) and across processes (pid); O_EXCL guards the rest.
  static std::atomic<uint64_t> counter{0};
  TempFile tmp;
  for (int attempt = 0; tmp.fd < 0; ++attempt) {
    std::string name = ".";
    name += target.filename().string();
    name += ".tmp." + std::to_string(::getpid()) + "." + std::to_string(counter.fetch_add(1));
    tmp.path = (dir / name).string();
    // 0666 & ~umask: the permissions a plain create would give, unlike mkstemp's 0600.
    tmp.fd = ::open(tmp.path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
    if (tmp.fd < 0 && (errno != EEXIST || attempt > 100)) {
      const int err = errno;
      tmp.path.clear();  // nothing was created
      fail_errno(path, "cannot create a temp file in " + dir.string(), err);
    }
  }
  write_all(path, tmp.fd, &header_len, 8);
  write_all(path, tmp.fd, text.data(), text.size());
  for (const Item& it : items) write_all(path, tmp.fd, it.data.raw_data(), size_t(it.data.numel()) * it.data.element_size());
  if (::fsync(tmp.fd) != 0) fail_errno(path, "fsync failed", errno);
  const int fd = tmp.fd;
  tmp.fd = -1;
  if (::close(fd) != 0) fail_errno(path, "close failed", errno);
  if (::rename(tmp.path.c_str(), path.c_str()) != 0) fail_errno(path, "cannot rename the temp file over it", errno);
  tmp.committed = true;
  // The rename is durable only once the directory is synced. Some filesystems cannot fsync a
  // directory (EINVAL); the file itself is complete by now either way.
  const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    const int rc = ::fsync(dfd), err = errno;
    ::close(dfd);
    if (rc != 0 && err != EINVAL)
      throw SafetensorsError("safetensors: " + path + ": written, but fsync of directory " + dir.string() +
                             " failed: " + std::strerror(err));
  }
}

// --- state dict ----------------------------------------------------------------------------------

void check_state_dict(const std::map<std::string, Shape>& expected, const SafetensorsFile& f) {
  std::vector<std::string> missing, unexpected, mismatched;
  for (const auto& [name, shape] : expected) {
    if (!f.contains(name)) {
      missing.push_back(name);
      continue;
    }
    const Shape found = f.shape(name);
    if (found != shape) mismatched.push_back(name + ": expected " + shape_str(shape) + " vs found " + shape_str(found));
  }
  for (const auto& name : f.names())
    if (!expected.count(name)) unexpected.push_back(name);
  std::sort(unexpected.begin(), unexpected.end());
  if (missing.empty() && unexpected.empty() && mismatched.empty()) return;
  std::string msg = "safetensors: " + f.path() + ": does not match the model's state dict (" + std::to_string(missing.size()) +
                    " missing, " + std::to_string(unexpected.size()) + " unexpected, " + std::to_string(mismatched.size()) +
                    " shape mismatches)";
  for (const auto& s : missing) msg += "\n  missing key: " + s;
  for (const auto& s : unexpected) msg += "\n  unexpected key: " + s;
  for (const auto& s : mismatched) msg += "\n  shape mismatch: " + s;
  throw SafetensorsError(msg);
}

}  // namespace vigt

#pragma once
// safetensors checkpoints (https://github.com/huggingface/safetensors): read, validate, write.
//
// File layout: u64 little-endian header length N, N bytes of UTF-8 JSON
//     {"<name>": {"dtype": "F32", "shape": [2, 3], "data_offsets": [begin, end]}, ...,
//      "__metadata__": {"<key>": "<value>", ...}}            (metadata optional)
// then the data section: each tensor's bytes, row-major, little-endian, at [begin, end) counted
// from the end of the header. Dtypes on disk: F32 F64 F16 BF16 I32 I64 U8.
//
// Reading validates the whole header before any tensor is handed out (see safetensors.cpp for the
// list of checks, which follow the reference huggingface implementation), so a model never sees a
// half-valid file. Every error is a SafetensorsError whose message names the file and the problem.
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "tensor/tensor.h"

namespace vigt {

class MappedFile;

struct SafetensorsError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// An opened, validated safetensors file. Tensors are zero-copy views into a read-only memory map
// of the file; every tensor handed out keeps the map alive, so they may outlive this object.
// Copies (SafetensorsFile is a cheap handle) share the map.
class SafetensorsFile {
 public:
  // path: a safetensors file. Maps it and validates the header and the data layout; throws
  // SafetensorsError naming `path` and the first problem found.
  static SafetensorsFile open(const std::string& path);

  // Tensor names in file order (by data offset).
  std::vector<std::string> names() const;
  bool contains(const std::string& name) const;
  // The tensor `name` as a contiguous CPU tensor. Zero-copy: its storage is the memory map, which is
  // mapped read-only - DO NOT WRITE to it (that faults); copy it (contiguous copy via cast/copy_into)
  // first if it must change. Only when the header length leaves the data misaligned for the dtype is
  // the tensor copied into an aligned buffer instead. Throws SafetensorsError for an unknown name.
  Tensor get(const std::string& name) const;
  DType dtype(const std::string& name) const;
  Shape shape(const std::string& name) const;
  // The "__metadata__" string -> string map (empty when the file has none).
  const std::map<std::string, std::string>& metadata() const;
  const std::string& path() const { return path_; }

  struct Entry {
    std::string name;
    DType dtype;
    Shape shape;
    uint64_t begin, end;  // byte offsets within the data section
  };

 private:
  const Entry& entry(const std::string& name) const;

  std::string path_;
  std::shared_ptr<const MappedFile> map_;
  size_t data_start_ = 0;  // 8 + header length
  std::vector<Entry> entries_;               // sorted by offset
  std::map<std::string, size_t> index_;      // name -> position in entries_
  std::map<std::string, std::string> metadata_;
};

// Every tensor of `path` by name (zero-copy views as SafetensorsFile::get gives them).
std::map<std::string, Tensor> load_safetensors(const std::string& path);

// Writes `tensors` (name, tensor) and `metadata` to `path` atomically: a temp file in the same
// directory, fsync, rename over `path`, fsync of the directory. Tensors may be non-contiguous or on
// CUDA (written contiguous, from host copies). Layout follows the reference writer so that files are
// deterministic and every tensor is aligned: tensors ordered by dtype size (largest first), then by
// name; offsets without gaps; header padded with spaces to a multiple of 8. Throws SafetensorsError
// naming `path` on a bad argument (duplicate or empty name, undefined tensor) or a write error (e.g.
// disk full); then any previous file at `path` is left as it was and the temp file is removed.
void save_safetensors(const std::string& path, const std::vector<std::pair<std::string, Tensor>>& tensors,
                      const std::map<std::string, std::string>& metadata = {});

// Model loading: `expected` is the model's state dict (name -> shape). Throws one SafetensorsError
// naming f.path() that lists every missing key, every unexpected key and every shape mismatch
// ("name: expected [a, b] vs found [c, d]"); returns normally when the file matches exactly.
void check_state_dict(const std::map<std::string, Shape>& expected, const SafetensorsFile& f);

}  // namespace vigt

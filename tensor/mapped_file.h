#pragma once
// MappedFile: a whole file mapped read-only into memory (POSIX mmap), unmapped when the last
// shared_ptr to it goes. safetensors checkpoints are read through it so that a 1.5 GB file costs
// page-cache pages only for the tensors actually touched, and tensors can be views over it.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>

namespace vigt {

class MappedFile {
 public:
  // path: a regular file. Throws std::runtime_error naming the path and the OS error when it cannot
  // be opened, is not a regular file or cannot be mapped. An empty file maps to size() == 0, data() == nullptr.
  static std::shared_ptr<MappedFile> open(const std::string& path);

  ~MappedFile();
  MappedFile(const MappedFile&) = delete;
  MappedFile& operator=(const MappedFile&) = delete;

  // The mapping is PROT_READ: writing through data() faults. Callers hand out const views only.
  const uint8_t* data() const { return data_; }
  size_t size() const { return size_; }
  const std::string& path() const { return path_; }

 private:
  MappedFile(std::string path, const uint8_t* data, size_t size) : path_(std::move(path)), data_(data), size_(size) {}
  std::string path_;
  const uint8_t* data_;
  size_t size_;
};

}  // namespace vigt

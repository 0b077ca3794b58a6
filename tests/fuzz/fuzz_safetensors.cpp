// Fuzz target: safetensors files (checkpoints, --init-weights, the official weights).
// The input is a whole file. open() must either validate it or throw a SafetensorsError naming it;
// a file that validates must hand out every tensor with the bytes its header promises, and must
// survive a save/reopen round trip unchanged.
#include <cstring>

#include "fuzz/fuzz_util.h"
#include "tensor/safetensors.h"

using namespace vigt;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::filesystem::path path = fuzz::scratch_dir() / "input.safetensors";
  static const std::filesystem::path copy = fuzz::scratch_dir() / "copy.safetensors";
  fuzz::write_file(path, data, size);
  try {
    const SafetensorsFile f = SafetensorsFile::open(path.string());
    std::vector<std::pair<std::string, Tensor>> tensors;
    for (const std::string& name : f.names()) {
      const Tensor t = f.get(name);
      if (t.shape() != f.shape(name) || t.dtype() != f.dtype(name)) fuzz::broken("get() disagrees with the header for " + name);
      // Touch every byte (ASan checks each read against the mapping's bounds).
      const auto* p = static_cast<const uint8_t*>(t.raw_data());
      uint8_t acc = 0;
      for (int64_t i = 0; i < t.numel() * int64_t(t.element_size()); ++i) acc ^= p[i];
      (void)*static_cast<volatile uint8_t*>(&acc);
      tensors.emplace_back(name, t);
    }
    save_safetensors(copy.string(), tensors, f.metadata());
    const SafetensorsFile g = SafetensorsFile::open(copy.string());
    if (g.names().size() != tensors.size() || g.metadata() != f.metadata()) fuzz::broken("the round trip lost tensors or metadata");
    for (const auto& [name, t] : tensors) {
      const Tensor u = g.get(name);
      const size_t n = size_t(t.numel()) * t.element_size();
      if (u.shape() != t.shape() || u.dtype() != t.dtype() || (n && std::memcmp(u.raw_data(), t.raw_data(), n) != 0))
        fuzz::broken("the round trip changed tensor " + name);
    }
  } catch (const SafetensorsError& e) {
    // Errors about the input name it; a failed save of a valid file would name the copy (and is a bug
    // unless the input holds names the writer refuses, which open() accepts: not possible today).
    fuzz::require_names(e.what(), path.string());
  }
  return 0;
}

#pragma once
// What every fuzz target shares: a scratch folder for the readers that take a path, and the oracle
// applied to every error a reader throws: its message must name the input and say what is wrong
// (the project's rule for bad input). A reader that crashes, hangs, trips a sanitizer, throws any
// other exception type, or throws a message that does not name the file fails the target.
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

namespace vigt::fuzz {

// One folder per process, in /dev/shm where it exists: the readers open a real file, and the
// millions of rewrites of a fuzzing run stay in memory instead of wearing the disk.
inline const std::filesystem::path& scratch_dir() {
  static const std::filesystem::path dir = [] {
    std::error_code ec;
    const std::filesystem::path base =
        std::filesystem::is_directory("/dev/shm", ec) ? std::filesystem::path("/dev/shm") : std::filesystem::temp_directory_path();
    std::filesystem::path d = base / ("vigt_fuzz_" + std::to_string(::getpid()));
    std::filesystem::create_directories(d);
    return d;
  }();
  return dir;
}

inline void write_file(const std::filesystem::path& path, const void* data, size_t size) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(static_cast<const char*>(data), std::streamsize(size));
  if (!out) {
    std::fprintf(stderr, "fuzz: cannot write the scratch file %s\n", path.string().c_str());
    std::abort();
  }
}

// The rule for error messages: the input's name, then a non-empty problem.
// With VIGT_FUZZ_VERBOSE set, every message is printed (the replay of a corpus then shows what a
// user would see for each input: docs/reliability.md quotes them).
inline void require_names(const std::string& message, const std::string& name) {
  static const bool verbose = std::getenv("VIGT_FUZZ_VERBOSE") != nullptr;
  if (verbose) std::fprintf(stderr, "  -> %s\n", message.c_str());
  const size_t at = message.find(name);
  if (at != std::string::npos && message.size() > at + name.size() + 2) return;
  std::fprintf(stderr, "fuzz: the error message does not name the input '%s' and a problem:\n  %s\n", name.c_str(), message.c_str());
  std::abort();
}

// Fails the target with `what` (a reader broke a promise about what it returns).
[[noreturn]] inline void broken(const std::string& what) {
  std::fprintf(stderr, "fuzz: %s\n", what.c_str());
  std::abort();
}

}  // namespace vigt::fuzz

#pragma once
// Where the tests find shared/ (fixtures, sample data): $VIGT_SHARED, else the path CMake was
// configured with (VIGT_SHARED_DIR, default ../shared next to the project). Tests never write there.
#include <cstdlib>
#include <filesystem>
#include <string>

namespace vigt::test {
inline std::filesystem::path shared_dir() {
  if (const char* env = std::getenv("VIGT_SHARED"); env && *env) return env;
  return VIGT_SHARED_DEFAULT;
}
inline std::filesystem::path shared_path(const std::string& relative) { return shared_dir() / relative; }
}  // namespace vigt::test

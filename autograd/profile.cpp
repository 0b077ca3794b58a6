#include "autograd/profile.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <mutex>
#include <string>
#include <vector>

#include "kernels/cuda/runtime.h"

namespace vigt::profile {

bool host_only();

namespace {
struct Table {
  std::mutex mutex;
  std::map<std::string, ProfileRow> entries;
  std::vector<ProfileRow> sorted() {
    std::lock_guard<std::mutex> lock(mutex);
    std::vector<ProfileRow> out;
    for (const auto& [name, row] : entries) {
      out.push_back(row);
      out.back().name = name;
    }
    std::sort(out.begin(), out.end(), [](const ProfileRow& a, const ProfileRow& b) { return a.seconds > b.seconds; });
    return out;
  }
  ~Table() {
    const std::vector<ProfileRow> rows = sorted();
    if (rows.empty()) return;
    double total = 0;
    for (const ProfileRow& r : rows) total += r.seconds;
    if (host_only()) std::fprintf(stderr, "\nVIGT_PROFILE=host: host time per op, the device not waited for");
    std::fprintf(stderr, "\nVIGT_PROFILE: %-40s %10s %8s %7s %10s\n", "op", "seconds", "calls", "share", "GFLOP/s");
    for (const ProfileRow& r : rows) {
      std::fprintf(stderr, "VIGT_PROFILE: %-40s %10.4f %8lld %6.1f%% ", r.name.c_str(), r.seconds, (long long)r.calls, 100 * r.seconds / total);
      if (r.flops > 0) std::fprintf(stderr, "%10.2f\n", r.flops / r.seconds / 1e9);
      else std::fprintf(stderr, "%10s\n", "-");
    }
    std::fprintf(stderr, "VIGT_PROFILE: %-40s %10.4f (nested scopes count twice)\n", "total", total);
  }
};
Table& table() {
  static Table t;
  return t;
}
}  // namespace

bool enabled() {
  static const bool on = [] {
    const char* v = std::getenv("VIGT_PROFILE");
    return v && *v && std::string(v) != "0";
  }();
  return on;
}

bool by_shape() {
  static const bool on = [] {
    const char* v = std::getenv("VIGT_PROFILE");
    return v && std::string(v) == "shapes";
  }();
  return on;
}

std::string product_shape(int64_t m, int64_t n, int64_t k) {
  char text[80];
  std::snprintf(text, sizeof text, "[%lld x %lld x %lld]", (long long)m, (long long)n, (long long)k);
  return text;
}

std::vector<ProfileRow> rows() { return table().sorted(); }

bool host_only() {
  static const bool on = [] {
    const char* v = std::getenv("VIGT_PROFILE");
    return v && std::string(v) == "host";
  }();
  return on;
}

double clock_now() {
  if (cuda::initialized() && !host_only()) cuda::synchronize();
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

void record(const char* name, const std::string& detail, double seconds, double flops) {
  Table& t = table();
  std::lock_guard<std::mutex> lock(t.mutex);
  const std::string key = detail.empty() ? std::string(name) : std::string(name) + " " + detail;
  ProfileRow& e = t.entries[key];  // its name is filled from the key when the table is read
  e.seconds += seconds;
  e.flops += flops;
  e.calls++;
}

}  // namespace vigt::profile

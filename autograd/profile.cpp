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
struct Entry {
  double seconds = 0, flops = 0;
  int64_t calls = 0;
};
struct Table {
  std::mutex mutex;
  std::map<std::string, Entry> entries;
  ~Table() {
    if (entries.empty()) return;
    std::vector<std::pair<std::string, Entry>> rows(entries.begin(), entries.end());
    std::sort(rows.begin(), rows.end(), [](const auto& a, const auto& b) { return a.second.seconds > b.second.seconds; });
    double total = 0;
    for (const auto& r : rows) total += r.second.seconds;
    if (host_only()) std::fprintf(stderr, "\nVIGT_PROFILE=host: host time per op, the device not waited for");
    std::fprintf(stderr, "\nVIGT_PROFILE: %-32s %10s %8s %7s %10s\n", "op", "seconds", "calls", "share", "GFLOP/s");
    for (const auto& [name, e] : rows) {
      std::fprintf(stderr, "VIGT_PROFILE: %-32s %10.4f %8lld %6.1f%% ", name.c_str(), e.seconds, (long long)e.calls, 100 * e.seconds / total);
      if (e.flops > 0) std::fprintf(stderr, "%10.2f\n", e.flops / e.seconds / 1e9);
      else std::fprintf(stderr, "%10s\n", "-");
    }
    std::fprintf(stderr, "VIGT_PROFILE: %-32s %10.4f (nested scopes count twice)\n", "total", total);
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

void record(const char* name, double seconds, double flops) {
  Table& t = table();
  std::lock_guard<std::mutex> lock(t.mutex);
  Entry& e = t.entries[name];
  e.seconds += seconds;
  e.flops += flops;
  e.calls++;
}

}  // namespace vigt::profile

#pragma once
// VIGT_PROFILE=1: time, calls and GFLOP/s per op, printed when the program exits.
//
// Every op's forward opens a ProfileScope with its name (and its FLOPs where they are known), and
// the backward engine opens one per node it runs, so the table splits the step into forward and
// backward per op family. When the variable is unset a scope costs one branch.
#include <chrono>
#include <cstdint>

namespace vigt::profile {

bool enabled();
void record(const char* name, double seconds, double flops);

class ProfileScope {
 public:
  explicit ProfileScope(const char* name, double flops = 0) : name_(name), flops_(flops) {
    if (enabled()) start_ = std::chrono::steady_clock::now();
  }
  ~ProfileScope() {
    if (enabled()) record(name_, std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count(), flops_);
  }
  ProfileScope(const ProfileScope&) = delete;
  ProfileScope& operator=(const ProfileScope&) = delete;

 private:
  const char* name_;
  double flops_;
  std::chrono::steady_clock::time_point start_;
};

}  // namespace vigt::profile

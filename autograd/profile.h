#pragma once
// VIGT_PROFILE=1: time, calls and GFLOP/s per op, printed when the program exits.
//
// Every op's forward opens a ProfileScope with its name (and its FLOPs where they are known), and
// the backward engine opens one per node it runs, so the table splits the step into forward and
// backward per op family. When the variable is unset a scope costs one branch (and an empty string).
//
// On the GPU an op only queues kernels, so once a CUDA device is in use every scope waits for the
// device at its start and end (clock_now): each op's GPU time lands in its own row. This makes a
// profiled run slower than a plain one (no overlap of host and device work); the shares are what
// it is for. VIGT_PROFILE=host skips that wait: each row is then the host's own time in the op
// (bookkeeping, launches, and any synchronizing copy inside it), which is what paces a GPU run
// whose host is slower than its kernels.
//
// VIGT_PROFILE=shapes splits the rows of the ops that name their operands' shapes (the linear layers'
// products as [M x N x K], the convolutions as input -> output channels, kernel, stride and size), for
// finding which of many products of one op family is slow.
#include <cstdint>
#include <string>
#include <vector>

namespace vigt::profile {

bool enabled();
bool by_shape();  // VIGT_PROFILE=shapes
// `detail` (may be empty) is appended to the row's name.
void record(const char* name, const std::string& detail, double seconds, double flops);
// "[M x N x K]" of a product, for ProfileScope::detail.
std::string product_shape(int64_t m, int64_t n, int64_t k);

struct ProfileRow {
  std::string name;  // the op, then its detail under VIGT_PROFILE=shapes
  double seconds = 0, flops = 0;
  int64_t calls = 0;
};
// The table so far, slowest first (what is printed at exit).
std::vector<ProfileRow> rows();
// Seconds on a steady clock, after waiting for the CUDA device's queued work if one is in use.
double clock_now();

class ProfileScope {
 public:
  explicit ProfileScope(const char* name, double flops = 0) : name_(name), flops_(flops) {
    if (enabled()) start_ = clock_now();
  }
  ~ProfileScope() {
    if (enabled()) record(name_, detail_, clock_now() - start_, flops_);
  }
  // Call only under by_shape(): building the text is not free.
  void detail(std::string text) { detail_ = std::move(text); }
  ProfileScope(const ProfileScope&) = delete;
  ProfileScope& operator=(const ProfileScope&) = delete;

 private:
  const char* name_;
  double flops_;
  double start_ = 0;
  std::string detail_;
};

}  // namespace vigt::profile

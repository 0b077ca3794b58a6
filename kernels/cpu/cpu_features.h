#pragma once
// Which SIMD instruction set the CPU kernels use, chosen at run time.
//
// One binary runs on any x86-64: per-ISA kernels are compiled into separate files with their own
// -m flags and picked here. detected_isa() is what the CPU supports; active_isa() is what kernels
// use - the detected one unless lowered by force_isa() or the VIGT_ISA environment variable
// (scalar | avx2 | avx512), which is how tests run every path on one machine.
#include <string>

namespace vigt::cpu {

enum class Isa { scalar = 0, avx2 = 1, avx512 = 2 };

Isa detected_isa();
Isa active_isa();
// Sets the ISA kernels use from now on; throws if the CPU lacks it.
void force_isa(Isa isa);
const char* isa_name(Isa isa);
Isa parse_isa(const std::string& name);  // throws on an unknown name

// RAII: runs a scope with a given ISA, restoring the previous one after.
class IsaGuard {
 public:
  explicit IsaGuard(Isa isa) : previous_(active_isa()) { force_isa(isa); }
  ~IsaGuard() { force_isa(previous_); }
  IsaGuard(const IsaGuard&) = delete;
  IsaGuard& operator=(const IsaGuard&) = delete;

 private:
  Isa previous_;
};

}  // namespace vigt::cpu

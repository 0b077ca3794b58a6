#include "kernels/cpu/cpu_features.h"

#include <atomic>
#include <cstdlib>
#include <stdexcept>

namespace vigt::cpu {

namespace {
Isa probe() {
#if defined(__x86_64__)
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") && __builtin_cpu_supports("avx512vl") &&
      __builtin_cpu_supports("avx512dq"))
    return Isa::avx512;
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) return Isa::avx2;
#endif
  return Isa::scalar;
}

std::atomic<int>& active() {
  static std::atomic<int> isa = [] {
    Isa best = probe();
    if (const char* env = std::getenv("VIGT_ISA")) {
      Isa asked = parse_isa(env);
      if (int(asked) > int(best)) throw std::runtime_error(std::string("VIGT_ISA=") + env + ": this CPU supports at most " + isa_name(best));
      best = asked;
    }
    return int(best);
  }();
  return isa;
}
}  // namespace

Isa detected_isa() {
  static const Isa isa = probe();
  return isa;
}

Isa active_isa() { return Isa(active().load(std::memory_order_relaxed)); }

void force_isa(Isa isa) {
  if (int(isa) > int(detected_isa()))
    throw std::runtime_error(std::string("force_isa: this CPU does not support ") + isa_name(isa));
  active().store(int(isa), std::memory_order_relaxed);
}

const char* isa_name(Isa isa) {
  switch (isa) {
    case Isa::scalar: return "scalar";
    case Isa::avx2: return "avx2";
    case Isa::avx512: return "avx512";
  }
  return "?";
}

Isa parse_isa(const std::string& name) {
  if (name == "scalar") return Isa::scalar;
  if (name == "avx2") return Isa::avx2;
  if (name == "avx512") return Isa::avx512;
  throw std::invalid_argument("unknown ISA '" + name + "' (expected scalar, avx2 or avx512)");
}

}  // namespace vigt::cpu

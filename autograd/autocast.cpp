#include "autograd/autocast.h"

namespace vigt::autograd {

namespace {
thread_local bool g_autocast_bf16 = false;
}

bool autocast_bf16() { return g_autocast_bf16; }
void set_autocast_bf16(bool enabled) { g_autocast_bf16 = enabled; }

}  // namespace vigt::autograd

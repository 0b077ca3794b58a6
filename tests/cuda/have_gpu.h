// The one GPU check of the CUDA tests: without a device (or in a build without CUDA) a test says it
// skipped and passes, as CI has no GPU; with one, the runtime is initialised before the test uses it.
#pragma once

#include <doctest/doctest.h>

#include "kernels/cuda/runtime.h"

namespace vigt::test {

inline bool have_gpu() {
  if (!cuda::available()) {
    MESSAGE("skipped: no CUDA device on this machine, or a build without CUDA");
    return false;
  }
  cuda::init();
  return true;
}

}  // namespace vigt::test

// Fuzz target: camera images (JPEG through libjpeg-turbo or stb_image, PNG and the rest through
// stb_image). The input is the image file's bytes. decode_image_bytes() must return u8 [3, H, W]
// or throw a DataError naming the image, with either JPEG decoder.
//
// The decoders themselves are Debian's libjpeg-turbo and libstb, which are not instrumented: the
// fuzzer gets no coverage from inside them and ASan checks only what crosses into our code (see
// docs/reliability.md). Inputs whose header claims more than 2^20 pixels are skipped: decoding them
// under the sanitizers takes seconds, and the size cap on that path has its own test
// (tests/reliability/test_bad_inputs.cpp).
#include <stb/stb_image.h>

#include <algorithm>

#include "data/data_error.h"
#include "data/image_io.h"
#include "fuzz/fuzz_util.h"

using namespace vigt;

namespace {
// The largest height x width of any byte pattern that looks like a JPEG frame header (SOF0-SOF15
// but DHT, JPG and DAC): conservative, it may skip an input that is not one.
int64_t largest_jpeg_frame(const uint8_t* p, size_t n) {
  int64_t largest = 0;
  for (size_t i = 0; i + 9 <= n; ++i)
    if (p[i] == 0xFF && p[i + 1] >= 0xC0 && p[i + 1] <= 0xCF && p[i + 1] != 0xC4 && p[i + 1] != 0xC8 && p[i + 1] != 0xCC)
      largest = std::max(largest, int64_t(p[i + 5] << 8 | p[i + 6]) * int64_t(p[i + 7] << 8 | p[i + 8]));
  return largest;
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string name = "fuzz-image.bin";
  int w = 0, h = 0, c = 0;
  if (size < (1u << 30) && stbi_info_from_memory(data, int(size), &w, &h, &c) && int64_t(w) * int64_t(h) > (int64_t(1) << 20)) return 0;
  if (largest_jpeg_frame(data, size) > (int64_t(1) << 20)) return 0;  // one stb cannot parse but libjpeg can
  for (const data::JpegDecoder decoder : {data::JpegDecoder::libjpeg_turbo, data::JpegDecoder::stb}) {
    try {
      const Tensor img = data::decode_image_bytes(data, size, name, decoder);
      if (img.dim() != 3 || img.size(0) != 3 || img.size(1) <= 0 || img.size(2) <= 0 || img.dtype() != DType::u8)
        fuzz::broken("decode_image_bytes returned " + shape_str(img.shape()));
    } catch (const data::DataError& e) {
      fuzz::require_names(e.what(), name);
    }
  }
  return 0;
}

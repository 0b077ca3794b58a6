#include "data/image_io.h"

#include <stb/stb_image.h>

#include <fstream>
#include <limits>
#include <memory>
#include <vector>

#include "data/data_error.h"

namespace vigt::data {

Tensor decode_image_bytes(const unsigned char* bytes, size_t size, const std::string& name) {
  if (size == 0) throw DataError(name, "image file is empty");
  if (size > size_t(std::numeric_limits<int>::max())) throw DataError(name, "image file is larger than 2 GiB");
  int w = 0, h = 0, channels_in_file = 0;
  // Ask for 3 components: stb converts grey / grey+alpha / RGBA to RGB itself.
  std::unique_ptr<unsigned char, void (*)(void*)> pixels(
      stbi_load_from_memory(bytes, int(size), &w, &h, &channels_in_file, 3), stbi_image_free);
  if (!pixels) {
    const char* why = stbi_failure_reason();
    throw DataError(name, std::string("cannot decode image (stb_image: ") + (why ? why : "unknown reason") + ")");
  }
  if (w <= 0 || h <= 0) throw DataError(name, "decoded image has no pixels");
  Tensor out = empty({3, h, w}, DType::u8);
  uint8_t* dst = out.data<uint8_t>();
  const unsigned char* src = pixels.get();
  const int64_t plane = int64_t(h) * w;
  // HWC -> CHW.
  for (int64_t p = 0; p < plane; ++p) {
    dst[p] = src[3 * p + 0];
    dst[plane + p] = src[3 * p + 1];
    dst[2 * plane + p] = src[3 * p + 2];
  }
  return out;
}

Tensor decode_image(const std::filesystem::path& path) {
  const std::string name = path.string();
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) throw DataError(name, "camera image file does not exist");
  std::ifstream f(path, std::ios::binary | std::ios::ate);
  if (!f) throw DataError(name, "cannot open camera image for reading");
  const std::streamsize size = f.tellg();
  if (size < 0) throw DataError(name, "cannot determine the size of the camera image");
  std::vector<unsigned char> bytes(static_cast<size_t>(size));
  f.seekg(0);
  if (size > 0 && !f.read(reinterpret_cast<char*>(bytes.data()), size))
    throw DataError(name, "short read of the camera image");
  return decode_image_bytes(bytes.data(), bytes.size(), name);
}

}  // namespace vigt::data

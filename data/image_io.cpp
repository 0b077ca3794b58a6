#include "data/image_io.h"

#include <stb/stb_image.h>

#include <algorithm>
#include <csetjmp>
#include <cstdio>
#include <fstream>
#include <limits>
#include <memory>
#include <vector>

// libjpeg's header needs size_t and FILE declared first.
#include <jpeglib.h>

#include "data/data_error.h"

namespace vigt::data {
namespace {

// Packed HWC RGB -> u8 [3, H, W].
Tensor hwc_to_chw(const unsigned char* src, int64_t h, int64_t w) {
  Tensor out = empty({3, h, w}, DType::u8);
  uint8_t* dst = out.data<uint8_t>();
  const int64_t plane = h * w;
  for (int64_t p = 0; p < plane; ++p) {
    dst[p] = src[3 * p + 0];
    dst[plane + p] = src[3 * p + 1];
    dst[2 * plane + p] = src[3 * p + 2];
  }
  return out;
}

// Camera images are a few megapixels; the largest sensors in driving datasets are about 8. A
// header claiming more than this is corrupt or hostile, and refusing it before decoding saves
// allocating gigabytes for a file of a few bytes (libjpeg allows 65500 x 65500, stb 2^24 a side).
constexpr uint64_t kMaxPixels = uint64_t(1) << 25;  // 33.5 megapixels: 8K UHD (7680 x 4320) fits

std::string too_many_pixels(uint64_t w, uint64_t h) {
  return "image is " + std::to_string(w) + " x " + std::to_string(h) + " pixels, more than the " + std::to_string(kMaxPixels) +
         "-pixel limit for camera images (a corrupt header?)";
}

bool is_jpeg(const unsigned char* bytes, size_t size) {
  return size >= 3 && bytes[0] == 0xFF && bytes[1] == 0xD8 && bytes[2] == 0xFF;
}

bool is_png(const unsigned char* bytes, size_t size) {
  static const unsigned char magic[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};
  return size >= 8 && std::equal(magic, magic + 8, bytes);
}

// libjpeg reports errors through a callback that must not return; we longjmp back out of the
// decode. Corrupt-data warnings (a truncated file, bad Huffman codes) are errors here too: libjpeg
// would otherwise fill the rest with grey and succeed, and PIL refuses such files as well.
struct JpegErrors {
  jpeg_error_mgr mgr;
  std::jmp_buf jump;
  char message[JMSG_LENGTH_MAX];
};

[[noreturn]] void jpeg_on_error(j_common_ptr cinfo) {
  auto* e = reinterpret_cast<JpegErrors*>(cinfo->err);
  (*cinfo->err->format_message)(cinfo, e->message);
  std::longjmp(e->jump, 1);
}

void jpeg_on_message(j_common_ptr cinfo, int level) {
  if (level < 0) jpeg_on_error(cinfo);  // level -1: a warning about corrupt data
}

// Only trivially destructible locals live in this frame, so the longjmp skips no destructor; the
// pixels go into the caller's vector. Returns false with `message` set on failure.
bool jpeg_decode_rgb(const unsigned char* bytes, size_t size, std::vector<unsigned char>& rgb, int64_t& h, int64_t& w,
                     JpegErrors& errors) {
  jpeg_decompress_struct cinfo;
  cinfo.err = jpeg_std_error(&errors.mgr);
  errors.mgr.error_exit = jpeg_on_error;
  errors.mgr.emit_message = jpeg_on_message;
  if (setjmp(errors.jump)) {
    jpeg_destroy_decompress(&cinfo);
    return false;
  }
  jpeg_create_decompress(&cinfo);
  jpeg_mem_src(&cinfo, bytes, static_cast<unsigned long>(size));
  jpeg_read_header(&cinfo, TRUE);
  if (uint64_t(cinfo.image_width) * cinfo.image_height > kMaxPixels) {
    std::snprintf(errors.message, sizeof errors.message, "%s", too_many_pixels(cinfo.image_width, cinfo.image_height).c_str());
    jpeg_destroy_decompress(&cinfo);
    return false;
  }
  cinfo.out_color_space = JCS_RGB;  // greyscale and YCbCr both come out as RGB, like PIL's convert('RGB')
  jpeg_start_decompress(&cinfo);
  h = cinfo.output_height;
  w = cinfo.output_width;
  rgb.resize(size_t(h * w * 3));
  while (cinfo.output_scanline < cinfo.output_height) {
    JSAMPROW row = rgb.data() + size_t(cinfo.output_scanline) * size_t(w) * 3;
    jpeg_read_scanlines(&cinfo, &row, 1);
  }
  jpeg_finish_decompress(&cinfo);
  jpeg_destroy_decompress(&cinfo);
  return true;
}

}  // namespace

Tensor decode_image_bytes(const unsigned char* bytes, size_t size, const std::string& name, JpegDecoder jpeg) {
  if (size == 0) throw DataError(name, "image file is empty");
  if (size > size_t(std::numeric_limits<int>::max())) throw DataError(name, "image file is larger than 2 GiB");
  // stb_image also reads BMP, GIF, PSD, TGA, ...: formats no camera writes, whose stb decoders
  // accept truncated files (a 100-byte BMP can claim 30 megapixels and "decode"). Only the two
  // formats of the frame layout get through.
  if (!is_jpeg(bytes, size) && !is_png(bytes, size)) throw DataError(name, "not a JPEG or PNG file (camera images must be one or the other)");
  if (jpeg == JpegDecoder::libjpeg_turbo && is_jpeg(bytes, size)) {
    std::vector<unsigned char> rgb;
    int64_t h = 0, w = 0;
    JpegErrors errors{};
    if (!jpeg_decode_rgb(bytes, size, rgb, h, w, errors))
      throw DataError(name, std::string("cannot decode image (libjpeg-turbo: ") + errors.message + ")");
    if (h <= 0 || w <= 0) throw DataError(name, "decoded image has no pixels");
    return hwc_to_chw(rgb.data(), h, w);
  }
  int w = 0, h = 0, channels_in_file = 0;
  if (stbi_info_from_memory(bytes, int(size), &w, &h, &channels_in_file) && uint64_t(w) * uint64_t(h) > kMaxPixels)
    throw DataError(name, too_many_pixels(uint64_t(w), uint64_t(h)));
  // Ask for 3 components: stb converts grey / grey+alpha / RGBA to RGB itself.
  std::unique_ptr<unsigned char, void (*)(void*)> pixels(
      stbi_load_from_memory(bytes, int(size), &w, &h, &channels_in_file, 3), stbi_image_free);
  if (!pixels) {
    const char* why = stbi_failure_reason();
    throw DataError(name, std::string("cannot decode image (stb_image: ") + (why ? why : "unknown reason") + ")");
  }
  if (w <= 0 || h <= 0) throw DataError(name, "decoded image has no pixels");
  return hwc_to_chw(pixels.get(), h, w);
}

Tensor decode_image(const std::filesystem::path& path, JpegDecoder jpeg) {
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
  return decode_image_bytes(bytes.data(), bytes.size(), name, jpeg);
}

}  // namespace vigt::data

#pragma once
// Decoding camera images from disk into the layout the model takes: u8 [3, H, W] (CHW, RGB).
#include <filesystem>
#include <string>

#include "tensor/tensor.h"

namespace vigt::data {

// Which library decodes JPEG files (PNG and the rest always go through stb_image).
//   stb:           stb_image's own IDCT and chroma upsampling. NOT bit-identical to PIL: on the
//                  real nuScenes frame none of the six decodes matches the fixture's
//                  decoded_rgb_sha256 (3.4 % of the 1600x900x3 values differ from PIL's, by at
//                  most 3, mean 0.045), and after Resize(56) 4343 of 99792 values of images_u8
//                  differ, each by 1 (tests/data/test_preprocess.cpp measures and pins this).
//   libjpeg_turbo: libjpeg-turbo with its defaults (islow IDCT, fancy upsampling), which is what
//                  PIL uses: the six decodes match decoded_rgb_sha256 and images_u8 comes out
//                  bit for bit. Use it when inputs must equal the official demo's.
enum class JpegDecoder { stb, libjpeg_turbo };

// Reads a JPEG or PNG and returns it as RGB.
//   path: the image file; greyscale and RGBA are converted to RGB (alpha dropped).
//   returns: u8 [3, H, W], contiguous, channel-major like the fixture's `images_u8`.
// Throws DataError naming the file when it is missing, unreadable, truncated, neither JPEG nor PNG,
// over 2^25 pixels (33.5 MP; a corrupt header, before anything is allocated) or not decodable.
Tensor decode_image(const std::filesystem::path& path, JpegDecoder jpeg = JpegDecoder::stb);

// Same, from bytes already in memory; `name` only labels error messages.
Tensor decode_image_bytes(const unsigned char* bytes, size_t size, const std::string& name,
                          JpegDecoder jpeg = JpegDecoder::stb);

}  // namespace vigt::data

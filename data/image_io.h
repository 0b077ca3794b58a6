#pragma once
// Decoding camera images from disk into the layout the model takes: u8 [3, H, W] (CHW, RGB).
#include <filesystem>

#include "tensor/tensor.h"

namespace vigt::data {

// Reads a JPEG or PNG (any format stb_image knows) and returns it as RGB.
//   path: the image file; greyscale and RGBA are converted to RGB (alpha dropped).
//   returns: u8 [3, H, W], contiguous, channel-major like the fixture's `images_u8`.
// Throws DataError naming the file when it is missing, unreadable or not a decodable image.
//
// The JPEG decode is stb_image's (its own integer IDCT and chroma upsampling), which is not
// bit-identical to PIL / libjpeg-turbo: see tests/data/test_preprocess.cpp for how far apart they are.
Tensor decode_image(const std::filesystem::path& path);

// Same, from bytes already in memory; `name` only labels error messages.
Tensor decode_image_bytes(const unsigned char* bytes, size_t size, const std::string& name);

}  // namespace vigt::data

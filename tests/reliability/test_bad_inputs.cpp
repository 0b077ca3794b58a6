// The bad inputs of docs/reliability.md that the readers used to get wrong (found by the fuzz
// targets, or while writing the table): each gives a DataError / SafetensorsError /
// std::runtime_error that names the file and the problem, with the message the table quotes.
#include <doctest/doctest.h>

#include <cstring>
#include <filesystem>
#include <iterator>
#include <fstream>
#include <string>
#include <vector>

#define STB_IMAGE_WRITE_IMPLEMENTATION
#define STB_IMAGE_WRITE_STATIC
#include <stb/stb_image_write.h>

#include "data/data_error.h"
#include "data/image_io.h"
#include "data/occ3d.h"
#include "data/synth/npz.h"
#include "tensor/safetensors.h"
#include "vigt/apps/checkpoint.h"
#include "vigt/apps/train_config.h"
#include "vigt/config.h"

namespace fs = std::filesystem;
using namespace vigt;

namespace {

template <typename F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return "(no error)";
}

std::string model_error(const std::string& json) {
  return error_of([&] { model::ViGTConfig::from_json_text(json, "bad.json"); });
}
std::string train_error(const std::string& json) {
  return error_of([&] { apps::TrainConfig::from_json_text(json, "bad.json"); });
}

// A stored zip holding one entry `name` with these bytes (CRC-32 correct), as numpy's savez lays
// it out minus the zip64 extras.
std::vector<uint8_t> zip_one(const std::string& name, const std::vector<uint8_t>& body) {
  std::vector<uint8_t> out;
  auto put = [&](std::vector<uint8_t>& v, uint64_t x, int n) {
    for (int i = 0; i < n; ++i) v.push_back(uint8_t(x >> (8 * i)));
  };
  const uint32_t crc = synth::crc32(body.data(), body.size());
  put(out, 0x04034b50, 4), put(out, 20, 2), put(out, 0, 2), put(out, 0, 2), put(out, 0, 4), put(out, crc, 4);
  put(out, body.size(), 4), put(out, body.size(), 4), put(out, name.size(), 2), put(out, 0, 2);
  out.insert(out.end(), name.begin(), name.end());
  out.insert(out.end(), body.begin(), body.end());
  const size_t cd = out.size();
  std::vector<uint8_t> c;
  put(c, 0x02014b50, 4), put(c, 20, 2), put(c, 20, 2), put(c, 0, 2), put(c, 0, 2), put(c, 0, 4), put(c, crc, 4);
  put(c, body.size(), 4), put(c, body.size(), 4), put(c, name.size(), 2), put(c, 0, 2), put(c, 0, 2), put(c, 0, 2), put(c, 0, 2);
  put(c, 0, 4), put(c, 0, 4);
  c.insert(c.end(), name.begin(), name.end());
  out.insert(out.end(), c.begin(), c.end());
  put(out, 0x06054b50, 4), put(out, 0, 2), put(out, 0, 2), put(out, 1, 2), put(out, 1, 2), put(out, c.size(), 4), put(out, cd, 4), put(out, 0, 2);
  return out;
}

std::vector<uint8_t> npy(const std::string& header_dict, size_t data_bytes) {
  std::string h = header_dict;
  h.append((64 - (10 + h.size() + 1) % 64) % 64, ' ');
  h += '\n';
  const std::string bytes = std::string("\x93NUMPY\x01\x00", 8) + char(h.size() & 0xFF) + char(h.size() >> 8) + h + std::string(data_bytes, '\0');
  return std::vector<uint8_t>(bytes.begin(), bytes.end());
}

std::string npz_error(const std::vector<uint8_t>& zip) {
  return error_of([&] { data::parse_npz_entries(zip, "labels.npz"); });
}

void append_bytes(void* context, void* data, int size) {
  auto* out = static_cast<std::vector<uint8_t>*>(context);
  out->insert(out->end(), static_cast<uint8_t*>(data), static_cast<uint8_t*>(data) + size);
}

}  // namespace

TEST_CASE("bad input/config: wrong JSON types, floats for integers, zero sizes") {
  const std::string e1 = model_error(R"({"name": 3})");
  CHECK(e1 == "bad.json: [json.exception.type_error.302] type must be string, but is number");
  const std::string e2 = model_error(R"({"backbone_constructor": {"depth": 2.5}})");
  CHECK(e2 == "bad.json: backbone_constructor.depth: 2.5 is not an integer (or not one that fits in 64 bits)");
  const std::string e3 = model_error(R"({"backbone_constructor": {"depth": 1e300}})");
  CHECK(e3 == "bad.json: backbone_constructor.depth: 1e+300 is not an integer (or not one that fits in 64 bits)");
  const std::string e4 = model_error(R"({"backbone_constructor": {"num_heads": 0}})");
  CHECK(e4 == "bad.json: backbone num_heads must be positive, not 0");
  const std::string e5 = model_error(R"({"vigt_hf_config": [1, 2]})");
  CHECK(e5 == "bad.json: vigt_hf_config: must be a JSON object, not a JSON array");
  const std::string e6 = model_error(R"({"projector_heads_override": {"attn_1": 4.5, "attn_2": 2}})");
  CHECK(e6 == "bad.json: projector_heads_override.attn_1: 4.5 is not an integer that fits in 64 bits");
  const std::string e7 = model_error(R"({"projector_heads_override": []})");
  CHECK(e7.rfind("bad.json: [json.exception.type_error.304] cannot use at() with array", 0) == 0);
}

TEST_CASE("bad input/train config: not an object, floats for integers, values that would divide by zero") {
  CHECK(train_error("[1, 2]") == "bad.json: the config must be a JSON object, not a JSON array");
  CHECK(train_error(R"({"train": {"steps": 1.5}})") == "bad.json: train.steps: 1.5 is not an integer (or not one that fits in 64 bits)");
  CHECK(train_error(R"({"train": {"bins": 0}})") == "bad.json: train: bins must be >= 1");
  CHECK(train_error(R"({"train": {"beta2": 1.0}})") == "bad.json: train: beta1 and beta2 must be in [0, 1)");
  CHECK(train_error(R"({"train": {"positives": -1}})") == "bad.json: train: positives and negatives must be >= 0 and not both 0");
  CHECK(train_error(R"({"train": {"tau": 0}})") == "bad.json: train: tau must be a positive number of metres");
}

TEST_CASE("bad input/npz: bad dtype, overflowing shape, deflate bomb claim, a name with control bytes") {
  const std::string e1 = npz_error(zip_one("semantics.npy", npy("{'descr': '|uX', 'fortran_order': False, 'shape': (2,), }", 2)));
  CHECK(e1 == "labels.npz [semantics.npy]: unsupported dtype '|uX'");
  const std::string e2 = npz_error(zip_one("semantics.npy", npy("{'descr': '|u1', 'fortran_order': False, 'shape': (4294967296, 4294967296), }", 0)));
  CHECK(e2 == "labels.npz [semantics.npy]: shape 4294967296, 4294967296 of '|u1' needs more bytes than 64 bits can count");
  const std::string e3 = npz_error(zip_one("semantics.npy", npy("{'descr': '|u1', 'fortran_order': False, 'shape': (99999999999999999999,), }", 0)));
  CHECK(e3 == "labels.npz [semantics.npy]: shape '99999999999999999999,' has a dimension too large for 64 bits");
  const std::string e4 = npz_error(zip_one(std::string("sem\0\n.npy", 9), npy("{'descr': '|u1', 'fortran_order': False, 'shape': (2,), }", 3)));
  CHECK(e4 == "labels.npz [sem\\x00\\x0A.npy]: data holds 3 bytes, the shape needs 2");
  // A deflated entry claiming 1 GB from a few bytes: refused before anything is allocated.
  std::vector<uint8_t> bomb = zip_one("semantics.npy", {0x03, 0x00});
  bomb[8] = 8;                                          // local header: method deflate
  bomb[bomb.size() - 22 - 46 - 13 + 10] = 8;            // central directory: method deflate
  const size_t usize_at = bomb.size() - 22 - 46 - 13 + 24;
  for (int i = 0; i < 4; ++i) bomb[usize_at + size_t(i)] = uint8_t(1'000'000'000u >> (8 * i));
  CHECK(npz_error(bomb) ==
        "labels.npz: entry 'semantics.npy' claims 1000000000 bytes uncompressed from 2 compressed, more than deflate can produce (or than 2 GiB)");
}

TEST_CASE("bad input/images: formats other than JPEG and PNG, headers claiming absurd sizes") {
  const unsigned char bmp[] = {'B', 'M', 0x66, 0, 0, 0, 0, 0, 0, 0, 0x36, 0, 0, 0, 0x28, 0, 0, 0, 4, 0, 0x7e, 0, 4, 0, 0, 0, 1, 0, 0x18, 0};
  const std::string e1 = error_of([&] { data::decode_image_bytes(bmp, sizeof bmp, "cam.bmp"); });
  CHECK(e1 == "cam.bmp: not a JPEG or PNG file (camera images must be one or the other)");
  // An 8x8 JPEG and PNG whose headers are patched to claim 8000 x 8000 pixels.
  std::vector<uint8_t> rgb(8 * 8 * 3, 100), jpg, png;
  stbi_write_jpg_to_func(append_bytes, &jpg, 8, 8, 3, rgb.data(), 90);
  stbi_write_png_to_func(append_bytes, &png, 8, 8, 3, rgb.data(), 8 * 3);
  for (size_t i = 0; i + 8 < jpg.size(); ++i)
    if (jpg[i] == 0xFF && jpg[i + 1] == 0xC0) {  // SOF0: length(2) precision(1) height(2) width(2)
      jpg[i + 5] = 8000 >> 8, jpg[i + 6] = 8000 & 0xFF, jpg[i + 7] = 8000 >> 8, jpg[i + 8] = 8000 & 0xFF;
      break;
    }
  for (int k = 0; k < 2; ++k) png[16 + 4 * size_t(k) + 2] = 8000 >> 8, png[16 + 4 * size_t(k) + 3] = 8000 & 0xFF;  // IHDR width, height
  const std::string limit = "image is 8000 x 8000 pixels, more than the 33554432-pixel limit for camera images (a corrupt header?)";
  CHECK(error_of([&] { data::decode_image_bytes(jpg.data(), jpg.size(), "cam.jpg", data::JpegDecoder::libjpeg_turbo); }) ==
        "cam.jpg: cannot decode image (libjpeg-turbo: " + limit + ")");
  CHECK(error_of([&] { data::decode_image_bytes(jpg.data(), jpg.size(), "cam.jpg", data::JpegDecoder::stb); }) == "cam.jpg: " + limit);
  CHECK(error_of([&] { data::decode_image_bytes(png.data(), png.size(), "cam.png"); }) == "cam.png: " + limit);
}

TEST_CASE("bad input/checkpoint metadata that is not a number") {
  const fs::path dir = fs::temp_directory_path() / ("vigt_test_bad_inputs_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  const fs::path p = dir / "ckpt-00000003.safetensors";
  save_safetensors(p.string(), {{"model/w", full({2}, 1.0)}},
                   {{"format", "vigt-checkpoint/1"}, {"step", "3x"}, {"optimizer_steps", "3"}, {"seed", "1"}, {"bad_steps", "0"},
                    {"best_val_loss", "1e300"}, {"data", "synth:seed=1,scenes=8"}, {"model_config", "{}"}, {"train_config", "{}"}});
  CHECK(error_of([&] { apps::read_checkpoint_meta(p); }) == p.string() + ": checkpoint metadata 'step' is \"3x\", not a number");
  CHECK(apps::list_checkpoints(dir).empty());  // --resume skips it (and says there is nothing to resume)
  fs::remove_all(dir);
}

TEST_CASE("good input/a small deflated npz (np.savez_compressed of small arrays) loads") {
  // stb's inflater read past the end of a short raw deflate stream and failed ("deflate stream is
  // corrupt"): found by the fuzz seeds, which are such files (Python's zipfile, numpy's layout).
  std::ifstream in(std::string(VIGT_FUZZ_CORPUS) + "/occ3d/deflated_bool_masks.npz", std::ios::binary);
  std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  REQUIRE(bytes.size() > 1);
  bytes.erase(bytes.begin());  // the fuzz target's mode byte (fuzz_occ3d.cpp)
  const auto arrays = data::parse_npz_entries(bytes, "deflated_bool_masks.npz");
  REQUIRE(arrays.size() == 3);
  CHECK(arrays.at("semantics").shape == std::vector<int64_t>{2, 3, 2});
  CHECK(arrays.at("mask_lidar").descr == "|b1");
  CHECK(arrays.at("semantics").bytes.at(5) == 5);  // i % 18, as make_seeds.py wrote it
}

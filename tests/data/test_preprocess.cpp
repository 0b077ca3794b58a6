// Image preprocessing against the official fixture (shared/fixtures/official-micro): size rules,
// the float antialiased resize, the uint8 rounding, the ImageNet normalisation, and how far
// stb_image's JPEG decode is from PIL's.
#include <doctest/doctest.h>

#include <omp.h>

#include <chrono>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

#include "data/frame.h"
#include "data/image_io.h"
#include "data/preprocess.h"
#include "sha256.h"
#include "tests/shared_path.h"
#include "tensor/safetensors.h"
#include "tensor/view.h"

using namespace vigt;
using namespace vigt::data;

namespace {

const std::string kIo = "fixtures/official-micro/io.safetensors";

nlohmann::json fixture_config() {
  std::ifstream f(vigt::test::shared_path("fixtures/official-micro/config.json"));
  REQUIRE(f.good());
  return nlohmann::json::parse(f);
}

// HWC bytes of a [3, H, W] u8 image: the layout of PIL's numpy array that the fixture hashed.
std::vector<uint8_t> to_hwc(const Tensor& chw) {
  const int64_t h = chw.size(1), w = chw.size(2);
  const uint8_t* p = chw.data<uint8_t>();
  std::vector<uint8_t> out(size_t(3 * h * w));
  for (int64_t c = 0; c < 3; ++c)
    for (int64_t k = 0; k < h * w; ++k) out[size_t(3 * k + c)] = p[c * h * w + k];
  return out;
}

}  // namespace

TEST_CASE("data/preprocess/sha256_known_answer") {
  const uint8_t abc[3] = {'a', 'b', 'c'};
  CHECK(vigt::test::sha256_hex(abc, 3) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  CHECK(vigt::test::sha256_hex(nullptr, 0) == "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
}

TEST_CASE("data/preprocess/size_rules") {
  // Fixture README: 1600x900 with S=56 -> 99x56; vigt-reference 2.1 / 7.1: S=192 -> 341x192, floored to 336x182.
  CHECK(shortest_side_size({900, 1600}, 56) == ImageSize{56, 99});
  CHECK(shortest_side_size({900, 1600}, 192) == ImageSize{192, 341});
  CHECK(shortest_side_size({1600, 900}, 192) == ImageSize{341, 192});
  CHECK(shortest_side_size({100, 100}, 50) == ImageSize{50, 50});
  CHECK(backbone_input_size({56, 99}) == ImageSize{56, 98});
  CHECK(backbone_input_size({192, 341}) == ImageSize{182, 336});
  CHECK_THROWS_AS(backbone_input_size({13, 99}), std::invalid_argument);
  CHECK_THROWS_AS(shortest_side_size({0, 10}, 5), std::invalid_argument);
  const SafetensorsFile io = SafetensorsFile::open(vigt::test::shared_path(kIo).string());
  CHECK(io.shape("images_u8") == Shape{6, 3, 56, 99});
  CHECK(io.shape("vit/input_resized_cam0") == Shape{3, 56, 98});
}

TEST_CASE("data/preprocess/resize_properties") {
  // A constant image stays constant (weights sum to 1 in float32: error of a 33-tap sum of
  // values <= 255 is below 33 * 255 * 2^-24 ~ 5e-4), and the same size is the identity.
  Tensor flat = full({2, 37, 91}, 200.0, DType::f32);
  const Tensor down = resize_bilinear_antialias(flat, {5, 11});
  for (double v : to_vector(down)) CHECK(std::abs(v - 200.0) < 1e-3);
  Tensor ramp = empty({1, 7, 9}, DType::f32);
  for (int64_t k = 0; k < 63; ++k) ramp.data<float>()[k] = float(k * k % 17);
  CHECK(to_vector(resize_bilinear_antialias(ramp, {7, 9})) == to_vector(ramp));
  // Upsampling by 2 with align_corners=False: output 1 sits at input 0.25 -> 0.75*a + 0.25*b.
  Tensor two = from_vector({10, 30}, {1, 1, 2});
  const auto up = to_vector(resize_bilinear_antialias(two, {1, 4}));
  CHECK(up[0] == doctest::Approx(10.0));
  CHECK(up[1] == doctest::Approx(15.0));
  CHECK(up[2] == doctest::Approx(25.0));
  CHECK(up[3] == doctest::Approx(30.0));
  CHECK_THROWS_AS(resize_bilinear_antialias(empty({3, 4}, DType::f32), {2, 2}), std::invalid_argument);
  CHECK_THROWS_AS(resize_shortest_side_u8(empty({3, 4, 4}, DType::f32), 2), std::invalid_argument);
}

TEST_CASE("data/preprocess/float_resize_matches_backbone_fixture") {
  // vit/input_resized_cam0 = F.interpolate(images_norm[0], (56, 98), bilinear, antialias) in
  // float32 on the CPU: the same aten kernel as the uint8 float path (here only its width pass;
  // the height stays 56). Reproducing its weights, tap order and FMAs, we expect and demand
  // bitwise equality: a plain multiply-add leaves 3201 values 1 ulp off, so this catches it.
  const SafetensorsFile io = SafetensorsFile::open(vigt::test::shared_path(kIo).string());
  const Tensor cam0 = view::select(io.get("images_norm"), 0, 0);
  const Tensor ours = resize_bilinear_antialias(cam0, backbone_input_size({cam0.size(1), cam0.size(2)}));
  const Tensor ref = io.get("vit/input_resized_cam0");
  REQUIRE(ours.shape() == ref.shape());
  const auto a = to_vector(ours), b = to_vector(ref);
  double max_err = 0;
  int64_t exact = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    max_err = std::max(max_err, std::abs(a[i] - b[i]));
    exact += a[i] == b[i];
  }
  MESSAGE("backbone resize vs fixture: " << exact << "/" << a.size() << " bitwise equal, max abs err " << max_err);
  CHECK(max_err == 0.0);
  CHECK(exact == int64_t(a.size()));
}

TEST_CASE("data/preprocess/normalize_matches_fixture") {
  // images_norm = (images_u8 * float(1/255) - mean) / std, each step one float32 rounding, as
  // ours: bitwise equal expected (three correctly rounded ops in the same order).
  const SafetensorsFile io = SafetensorsFile::open(vigt::test::shared_path(kIo).string());
  const Tensor u8 = io.get("images_u8"), ref = io.get("images_norm");
  int64_t mismatches = 0;
  for (int64_t cam = 0; cam < u8.size(0); ++cam) {
    const auto ours = to_vector(normalize_imagenet(view::select(u8, 0, cam)));
    const auto want = to_vector(view::select(ref, 0, cam));
    for (size_t i = 0; i < ours.size(); ++i) mismatches += ours[i] != want[i];
  }
  CHECK(mismatches == 0);
}

namespace {

struct DecodeStats {
  int64_t sha_equal = 0;                              // cameras whose decode hashes like PIL's
  int64_t differ = 0, total = 0, max_diff = 0;        // resized to S=56 vs the fixture's images_u8
  double sum_diff = 0;
};

DecodeStats compare_with_images_u8(JpegDecoder decoder) {
  const nlohmann::json config = fixture_config();
  const SafetensorsFile io = SafetensorsFile::open(vigt::test::shared_path(kIo).string());
  const Tensor ref = io.get("images_u8");
  LoadOptions options;
  options.jpeg_decoder = decoder;
  const Frame frame = load_frame(vigt::test::shared_path("data/nuscenes-sample"), options);
  REQUIRE(frame.cameras.size() == 6);
  ImagePreprocessor pre(ref.size(2));  // S = 56, the fixture's shortest side
  DecodeStats st;
  for (int64_t cam = 0; cam < 6; ++cam) {
    const auto& entry = config["cameras"][size_t(cam)];
    REQUIRE(entry["channel"].get<std::string>() == frame.cameras[size_t(cam)].channel);
    const Tensor& image = frame.cameras[size_t(cam)].image;
    const auto hwc = to_hwc(image);
    st.sha_equal += vigt::test::sha256_hex(hwc.data(), hwc.size()) == entry["decoded_rgb_sha256"].get<std::string>();
    const auto ours = to_vector(pre.resize_u8(image));
    const auto want = to_vector(view::select(ref, 0, cam));
    REQUIRE(ours.size() == want.size());
    for (size_t i = 0; i < ours.size(); ++i) {
      const int64_t d = int64_t(std::abs(ours[i] - want[i]));
      st.differ += d != 0;
      st.max_diff = std::max(st.max_diff, d);
      st.sum_diff += double(d);
      ++st.total;
    }
  }
  return st;
}

}  // namespace

TEST_CASE("data/preprocess/real_frame_libjpeg_is_bit_exact") {
  // libjpeg-turbo with default settings is PIL's decoder: the decoded buffers must hash like
  // config.json's decoded_rgb_sha256, and then the whole uint8 path (decode, antialiased resize,
  // round half to even) must reproduce images_u8 exactly - no tolerance.
  const DecodeStats st = compare_with_images_u8(JpegDecoder::libjpeg_turbo);
  MESSAGE("libjpeg-turbo: sha256 equal for " << st.sha_equal << "/6; images_u8: " << st.differ << "/" << st.total << " differ");
  CHECK(st.sha_equal == 6);
  CHECK(st.total == 6 * 3 * 56 * 99);
  CHECK(st.differ == 0);
}

TEST_CASE("data/preprocess/real_frame_stb_within_one_level") {
  // stb_image decodes JPEG with its own IDCT and chroma upsampling, so its pixels differ from
  // PIL's (measured here: 0/6 hashes equal; full-resolution differences in the next test). The
  // resize averages ~16x16 source pixels per output, which shrinks per-pixel decode noise, so the
  // uint8 result may only flip a rounding: at most 1 level, measured 4343/99792 values (4.4 %,
  // mean 0.044). The bound on the fraction (10 %) leaves room for another stb version while still
  // failing if the resize itself went wrong (a broken filter moves most values).
  const DecodeStats st = compare_with_images_u8(JpegDecoder::stb);
  MESSAGE("stb_image: sha256 equal for " << st.sha_equal << "/6; images_u8: " << st.differ << "/" << st.total
          << " values differ, max " << st.max_diff << ", mean " << st.sum_diff / double(st.total));
  CHECK(st.total == 6 * 3 * 56 * 99);
  CHECK(st.max_diff <= 1);
  CHECK(double(st.differ) < 0.10 * double(st.total));
}

TEST_CASE("data/preprocess/stb_vs_libjpeg_full_resolution") {
  // How far stb's decode is from PIL's (= libjpeg-turbo's, proven by the hashes above) before any
  // resize; reported, and bounded loosely (JPEG decoders that both follow the standard agree to a
  // few levels; a wrong colour conversion or upsampling would be off by tens).
  const auto files = load_frame(vigt::test::shared_path("data/nuscenes-sample"), [] {
    LoadOptions o;
    o.load_images = false;
    return o;
  }()).cameras;
  int64_t differ = 0, total = 0, max_diff = 0;
  double sum = 0;
  for (const CameraView& cam : files) {
    const Tensor a = decode_image(cam.file, JpegDecoder::stb), b = decode_image(cam.file, JpegDecoder::libjpeg_turbo);
    REQUIRE(a.shape() == b.shape());
    const uint8_t *pa = a.data<uint8_t>(), *pb = b.data<uint8_t>();
    for (int64_t i = 0; i < a.numel(); ++i) {
      const int64_t d = std::abs(int64_t(pa[i]) - int64_t(pb[i]));
      differ += d != 0;
      max_diff = std::max(max_diff, d);
      sum += double(d);
      ++total;
    }
  }
  MESSAGE("stb vs libjpeg-turbo at 1600x900: " << differ << "/" << total << " values differ ("
          << 100.0 * double(differ) / double(total) << " %), max " << max_diff << ", mean " << sum / double(total));
  CHECK(differ > 0);  // if this fails stb became PIL-exact: tighten real_frame_stb_within_one_level to 0
  CHECK(max_diff <= 16);
}

TEST_CASE("data/preprocess/thread_count_independent") {
  // Each output value is one thread's sequential sum, so 1 and 2 threads must agree bit for bit
  // (the 1600x900 image is far above the parallel threshold, so the team really splits).
  const Frame frame = load_frame(vigt::test::shared_path("data/nuscenes-sample"));
  const Tensor& image = frame.cameras[1].image;
  const int before = omp_get_max_threads();
  omp_set_num_threads(1);
  const auto one = to_vector(ImagePreprocessor(192)(image));
  omp_set_num_threads(2);
  const auto two = to_vector(ImagePreprocessor(192)(image));
  omp_set_num_threads(before);
  CHECK(one.size() == size_t(3 * 192 * 341));
  CHECK(one == two);
}

TEST_CASE("data/preprocess/fma_dispatch_bit_identical") {
  // The AVX2+FMA rows and the portable rows (std::fma through libm) must round identically: an FMA
  // is exactly rounded whichever way it is computed. Checked on a real camera, width and height passes.
  const Frame frame = load_frame(vigt::test::shared_path("data/nuscenes-sample"));
  const Tensor& image = frame.cameras[4].image;
  detail::force_portable_resize(true);
  const auto portable = to_vector(resize_bilinear_antialias(cast(image, DType::f32), {71, 133}));
  detail::force_portable_resize(false);
  const auto dispatched = to_vector(resize_bilinear_antialias(cast(image, DType::f32), {71, 133}));
  CHECK(portable.size() == size_t(3 * 71 * 133));
  CHECK(portable == dispatched);
}

// Fuzz target: calib.json, the calibration of a nuScenes-style frame.
// The input is calib.json; the folder also holds a small valid sweep ("sweep.pcd.bin") and camera
// images ("front.png", 8x8 PNG; "back.jpg", 8x8 JPEG) for it to name. load_frame() must return a
// consistent frame or throw a DataError naming a file of the frame.
#include <cmath>
#include <cstring>
#include <vector>

#define STB_IMAGE_WRITE_IMPLEMENTATION
#define STB_IMAGE_WRITE_STATIC
#include <stb/stb_image_write.h>

#include "data/data_error.h"
#include "data/frame.h"
#include "fuzz/fuzz_util.h"

using namespace vigt;

namespace {

void append_bytes(void* context, void* data, int size) {
  auto* out = static_cast<std::vector<uint8_t>*>(context);
  out->insert(out->end(), static_cast<uint8_t*>(data), static_cast<uint8_t*>(data) + size);
}

std::filesystem::path make_frame_dir() {
  const std::filesystem::path d = fuzz::scratch_dir() / "calib_frame";
  std::filesystem::create_directories(d);
  // Points 5-30 m around the sensor, and two inside the 2.5 m range cut.
  std::vector<float> sweep;
  for (int i = 0; i < 40; ++i) {
    const float a = float(i) * 0.4f, r = 5.0f + float(i % 6) * 5.0f;
    sweep.insert(sweep.end(), {r * std::cos(a), r * std::sin(a), -1.5f + 0.1f * float(i % 10), float(i), float(i % 32)});
  }
  sweep.insert(sweep.end(), {1, 0, 0, 0, 0, 0, 1, 0, 0, 1});
  fuzz::write_file(d / "sweep.pcd.bin", sweep.data(), sweep.size() * sizeof(float));
  std::vector<uint8_t> rgb(8 * 8 * 3);
  for (size_t i = 0; i < rgb.size(); ++i) rgb[i] = uint8_t(i * 7);
  std::vector<uint8_t> png, jpg;
  stbi_write_png_to_func(append_bytes, &png, 8, 8, 3, rgb.data(), 8 * 3);
  stbi_write_jpg_to_func(append_bytes, &jpg, 8, 8, 3, rgb.data(), 90);
  fuzz::write_file(d / "front.png", png.data(), png.size());
  fuzz::write_file(d / "back.jpg", jpg.data(), jpg.size());
  return d;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::filesystem::path dir = make_frame_dir();
  fuzz::write_file(dir / "calib.json", data, size);
  try {
    const data::Frame f = data::load_frame(dir);
    if (f.cameras.empty() || f.front_camera_idx < 0 || f.front_camera_idx >= int64_t(f.cameras.size()))
      fuzz::broken("load_frame: no front camera among the cameras");
    for (const auto& cam : f.cameras) {
      if (cam.image.dim() != 3 || cam.image.size(0) != 3 || cam.width != cam.image.size(2) || cam.height != cam.image.size(1))
        fuzz::broken("load_frame: camera " + cam.channel + " has an image that disagrees with its size");
      for (const Tensor* m : {&cam.intrinsics, &cam.cam_to_ego, &cam.ego_to_cam}) {
        const double* v = m->data<double>();
        for (int64_t i = 0; i < m->numel(); ++i)
          if (!std::isfinite(v[i])) fuzz::broken("load_frame: camera " + cam.channel + " has a non-finite matrix");
      }
    }
    const float* p = f.points.data<float>();
    for (int64_t i = 0; i < f.points.numel(); ++i)
      if (!std::isfinite(p[i])) fuzz::broken("load_frame returned a non-finite point");
  } catch (const data::DataError& e) {
    // calib.json itself, or the sweep or an image it names: a file of the frame either way.
    fuzz::require_names(e.what(), dir.string());
  }
  return 0;
}

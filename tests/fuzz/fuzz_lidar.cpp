// Fuzz target: the .pcd.bin LiDAR sweep (float32 x, y, z, intensity, ring per point).
// The input is the sweep file. read_lidar_sweep() and load_frame() (calibration fixed and valid,
// images skipped) must return finite points or throw a DataError naming the sweep.
#include <cmath>
#include <cstring>

#include "data/data_error.h"
#include "data/frame.h"
#include "fuzz/fuzz_util.h"

using namespace vigt;

namespace {
// One camera, one LiDAR 1.8 m up and 0.9 m forward: the sample's layout at its smallest.
const char* kCalib = R"({
  "format": "vigt-nuscenes-frame-calib/1",
  "lidar": {"file": "sweep.pcd.bin",
            "T_lidar_to_ego": [[1, 0, 0, 0.9], [0, 1, 0, 0], [0, 0, 1, 1.8], [0, 0, 0, 1]]},
  "cameras": {"CAM_FRONT": {"file": "front.png", "width": 8, "height": 8,
                            "K": [[4, 0, 4], [0, 4, 4], [0, 0, 1]],
                            "T_cam_to_ego": [[0, 0, 1, 1.5], [-1, 0, 0, 0], [0, -1, 0, 1.5], [0, 0, 0, 1]]}}
})";
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::filesystem::path dir = [] {
    std::filesystem::path d = fuzz::scratch_dir() / "lidar_frame";
    std::filesystem::create_directories(d);
    fuzz::write_file(d / "calib.json", kCalib, std::strlen(kCalib));
    return d;
  }();
  const std::filesystem::path sweep = dir / "sweep.pcd.bin";
  fuzz::write_file(sweep, data, size);
  try {
    const Tensor raw = data::read_lidar_sweep(sweep);
    if (raw.dim() != 2 || raw.size(1) != 5 || raw.size(0) * 20 != int64_t(size)) fuzz::broken("read_lidar_sweep: wrong shape");
    const float* v = raw.data<float>();
    for (int64_t i = 0; i < raw.numel(); ++i)
      if (!std::isfinite(v[i])) fuzz::broken("read_lidar_sweep returned a non-finite value");
  } catch (const data::DataError& e) {
    fuzz::require_names(e.what(), sweep.string());
  }
  try {
    data::LoadOptions options;
    options.load_images = false;
    const data::Frame f = data::load_frame(dir, options);
    const auto& c = f.counts;
    if (c.raw != c.near_range + c.ego_box + c.kept || c.kept != f.points.size(0) || c.kept <= 0)
      fuzz::broken("load_frame: the filter counts do not add up");
    const float* p = f.points.data<float>();
    for (int64_t i = 0; i < f.points.numel(); ++i)
      if (!std::isfinite(p[i])) fuzz::broken("load_frame returned a non-finite point");
  } catch (const data::DataError& e) {
    fuzz::require_names(e.what(), sweep.string());
  }
  return 0;
}

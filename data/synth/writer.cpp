#include "data/synth/writer.h"

#include <stb/stb_image_write.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <exception>
#include <fstream>
#include <cstring>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>

#include <omp.h>

#include "data/data_error.h"
#include "data/synth/npz.h"

namespace vigt::synth {
namespace {

namespace fs = std::filesystem;
using Json = nlohmann::ordered_json;

Json rows_json(const std::array<double, 16>& m, int rows, int cols) {
  Json out = Json::array();
  for (int r = 0; r < rows; ++r) {
    Json row = Json::array();
    for (int c = 0; c < cols; ++c) row.push_back(m[size_t(r * cols + c)]);
    out.push_back(row);
  }
  return out;
}

void write_bytes(const fs::path& path, const void* data, size_t size) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  if (!f || !f.write(static_cast<const char*>(data), std::streamsize(size)) || !f.flush())
    throw data::DataError(path.string(), "cannot write the file");
}

void append_png(void* context, void* data, int size) {
  auto* out = static_cast<std::vector<uint8_t>*>(context);
  const auto* p = static_cast<const uint8_t*>(data);
  out->insert(out->end(), p, p + size);
}

std::string lidar_file(const LidarModel& m) { return m.name + ".pcd.bin"; }

Json config_json(const SynthConfig& c) {
  Json j;
  j["image_short_side"] = c.image_short_side;
  j["ssaa"] = c.ssaa;
  j["lidar_azimuth_steps"] = c.lidar_azimuth_steps;
  j["ground_truth"] = c.ground_truth == SynthConfig::GroundTruth::validation ? "validation"
                      : c.ground_truth == SynthConfig::GroundTruth::always   ? "always"
                                                                             : "never";
  j["render_images"] = c.render_images;
  return j;
}

}  // namespace

std::string calib_json_text(const SynthSample& s) {
  Json j;
  j["format"] = "vigt-nuscenes-frame-calib/1";
  j["dataset"] = s.frame.dataset;
  j["scene_name"] = s.name;
  j["scene_token"] = s.name;
  j["sample_token"] = s.name;
  j["timestamp_us"] = s.frame.timestamp_us;
  j["generator"] = {{"version", kGeneratorVersion}, {"dataset_seed", s.dataset_seed}, {"index", s.index},
                    {"sample_seed", s.seed}, {"family", family_name(s.family)}, {"layout", family_name(s.rig.layout)},
                    {"split", split_name(s.split)}};
  j["conventions"] = {{"ego", "x forward, y left, z up; origin at the rear axle on the ground"},
                      {"camera", "OpenCV: x right, y down, z optical axis; pixel (i, j) centre at (i + 0.5, j + 0.5)"},
                      {"matrices", "row-major 4x4, T_a_to_b maps frame a points into frame b"},
                      {"point_layout", "float32 x, y, z, intensity, ring; sensor frame"}};
  Json lidars = Json::array();
  for (const LidarSweep& sw : s.sweeps) {
    Json l;
    l["file"] = lidar_file(sw.model);
    l["num_points"] = sw.size();
    l["point_layout"] = "x,y,z,intensity,ring float32 little-endian, sensor frame";
    l["T_lidar_to_ego"] = rows_json(rigid_rows(sw.model.lidar_to_ego), 4, 4);
    l["name"] = sw.model.name;
    l["elevations_deg"] = sw.model.elevations_deg;
    l["azimuth_steps"] = sw.model.azimuth_steps;
    l["min_range"] = sw.model.min_range;
    l["max_range"] = sw.model.max_range;
    lidars.push_back(l);
  }
  // One unit: the nuScenes "lidar" object; several: "lidars" (each point keeps its own origin).
  if (lidars.size() == 1) j["lidar"] = lidars[0];
  else j["lidars"] = lidars;
  Json order = Json::array();
  for (const CameraModel& c : s.rig.cameras) order.push_back(c.name);
  j["camera_order"] = order;
  Json cams = Json::object();
  for (const CameraModel& c : s.rig.cameras) {
    Json cj;
    cj["file"] = c.name + ".png";
    cj["width"] = c.width;
    cj["height"] = c.height;
    cj["timestamp_us"] = s.frame.timestamp_us;
    cj["K"] = rows_json({c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0}, 3, 3);
    cj["T_cam_to_ego"] = rows_json(rigid_rows(c.cam_to_ego), 4, 4);
    cj["is_front"] = c.is_front;
    cams[c.name] = cj;
  }
  j["cameras"] = cams;
  j["ego_box"] = {{"x_min", -1.0}, {"x_max", 3.5}, {"half_width", 1.0}, {"z_min", 0.0}, {"z_max", 1.6}};
  return j.dump(1) + "\n";
}

void write_png(const fs::path& path, const Tensor& image) {
  if (image.dtype() != DType::u8 || image.dim() != 3 || image.size(0) != 3)
    throw std::invalid_argument("write_png: expected a u8 [3, H, W] tensor for " + path.string());
  const Tensor img = contiguous_copy(image);
  const int H = int(img.size(1)), W = int(img.size(2));
  std::vector<uint8_t> hwc(size_t(H) * size_t(W) * 3);
  const uint8_t* p = img.data<uint8_t>();
  for (int c = 0; c < 3; ++c)
    for (int i = 0; i < H * W; ++i) hwc[size_t(i) * 3 + size_t(c)] = p[size_t(c) * size_t(H * W) + size_t(i)];
  std::vector<uint8_t> png;
  if (!stbi_write_png_to_func(append_png, &png, W, H, 3, hwc.data(), W * 3))
    throw data::DataError(path.string(), "PNG encoding failed");
  write_bytes(path, png.data(), png.size());
}

void write_sample(const SynthSample& s, const fs::path& dir) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) throw data::DataError(dir.string(), "cannot create the scene folder: " + ec.message());
  if (s.images.size() != s.rig.cameras.size())
    throw std::invalid_argument("write_sample: " + s.name + " has no rendered images (SynthConfig::render_images was off)");
  for (size_t c = 0; c < s.rig.cameras.size(); ++c) write_png(dir / (s.rig.cameras[c].name + ".png"), s.images[c]);
  for (const LidarSweep& sw : s.sweeps) write_bytes(dir / lidar_file(sw.model), sw.points.data(), sw.points.size() * sizeof(float));
  const std::string calib = calib_json_text(s);
  write_bytes(dir / "calib.json", calib.data(), calib.size());
  if (s.gt) {
    const OccupancyGT& g = *s.gt;
    const std::vector<int64_t> shape = {g.spec.nx, g.spec.ny, g.spec.nz};
    std::vector<NpyArray> arrays = {{"semantics", "|u1", shape, g.semantics},
                                    {"mask_lidar", "|u1", shape, g.mask_lidar},
                                    {"mask_camera", "|u1", shape, g.mask_camera}};
    NpyArray h{"ground_height", "<f4", {g.spec.nx, g.spec.ny}, {}};
    h.data.resize(g.ground_height.size() * sizeof(float));
    std::memcpy(h.data.data(), g.ground_height.data(), h.data.size());
    arrays.push_back(std::move(h));
    write_npz(dir / "occupancy.npz", arrays);
  }
}

void write_dataset(uint64_t seed, int64_t num_scenes, const fs::path& out, const SynthConfig& config, int threads) {
  if (num_scenes < 1) throw std::invalid_argument("write_dataset: --scenes must be >= 1, got " + std::to_string(num_scenes));
  config.validate();
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) throw data::DataError(out.string(), "cannot create the output folder: " + ec.message());
  if (threads <= 0) threads = int(std::max(1u, std::thread::hardware_concurrency()));
  threads = int(std::min<int64_t>(threads, num_scenes));

  struct Entry { std::string family, split; bool gt = false; size_t cameras = 0, points = 0; };
  std::vector<Entry> entries(static_cast<size_t>(num_scenes));
  std::atomic<int64_t> next{0};
  std::exception_ptr error;
  std::mutex error_mutex;
  // Several scenes at once: each thread renders its own with one OpenMP thread (the renderer's
  // parallel rows would otherwise start a team of every core on each of them).
  const int saved_omp_threads = omp_get_max_threads();
  auto work = [&] {
    if (threads > 1) omp_set_num_threads(1);
    while (true) {
      const int64_t i = next.fetch_add(1);
      if (i >= num_scenes) return;
      try {
        const SynthSample s = generate_sample(seed, i, config);
        write_sample(s, out / s.name);
        Entry& e = entries[size_t(i)];
        e.family = family_name(s.family), e.split = split_name(s.split), e.gt = s.gt.has_value();
        e.cameras = s.rig.cameras.size();
        for (const LidarSweep& sw : s.sweeps) e.points += size_t(sw.size());
      } catch (...) {
        std::lock_guard<std::mutex> lock(error_mutex);
        if (!error) error = std::current_exception();
        next = num_scenes;
        return;
      }
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
  omp_set_num_threads(saved_omp_threads);
  if (error) std::rethrow_exception(error);

  Json index;
  index["format"] = "vigt-synth-index/1";
  index["generator"] = kGeneratorVersion;
  index["seed"] = seed;
  index["num_scenes"] = num_scenes;
  index["heldout_family"] = family_name(kHeldOutFamily);
  index["config"] = config_json(config);
  index["voxel_grid"] = {{"roi_min", {-40.0, -40.0, -1.0}}, {"roi_max", {40.0, 40.0, 5.4}}, {"voxel", 0.4},
                         {"shape", {200, 200, 16}}, {"order", "[x][y][z], C order"}, {"free_label", 17}};
  index["labels"] = {{"barrier", 1}, {"car", 4}, {"pedestrian", 7}, {"traffic_cone", 8}, {"truck", 10}, {"road", 11},
                     {"sidewalk", 13}, {"terrain", 14}, {"manmade", 15}, {"vegetation", 16}, {"free", 17}};
  Json scenes = Json::array();
  for (int64_t i = 0; i < num_scenes; ++i) {
    const Entry& e = entries[size_t(i)];
    scenes.push_back({{"name", scene_name(i)}, {"dir", scene_name(i)}, {"index", i}, {"family", e.family},
                      {"split", e.split}, {"ground_truth", e.gt ? Json("occupancy.npz") : Json(nullptr)},
                      {"cameras", e.cameras}, {"lidar_points", e.points}});
  }
  index["scenes"] = scenes;
  const std::string text = index.dump(1) + "\n";
  write_bytes(out / "scenes.json", text.data(), text.size());
}

Tensor render_preview(const SynthSample& s) {
  if (s.images.empty() || !s.gt) throw std::invalid_argument("render_preview: the sample needs rendered images and ground truth");
  const int scale = 2, cols = 2;
  int cell_w = 0, cell_h = 0;
  for (const CameraModel& c : s.rig.cameras) cell_w = std::max(cell_w, c.width * scale), cell_h = std::max(cell_h, c.height * scale);
  const int n = int(s.rig.cameras.size()), rows = (n + cols - 1) / cols;
  const int pad = 4, bev = 400;
  const int cams_w = cols * cell_w + (cols + 1) * pad, cams_h = rows * cell_h + (rows + 1) * pad;
  const int W = cams_w + 2 * bev + 2 * pad, H = std::max(cams_h, bev + 2 * pad);
  Tensor out = full({3, H, W}, 24, DType::u8);
  uint8_t* p = out.data<uint8_t>();
  auto put = [&](int x, int y, uint8_t r, uint8_t g, uint8_t b) {
    if (x < 0 || y < 0 || x >= W || y >= H) return;
    p[size_t(y) * W + x] = r, p[size_t(H) * W + size_t(y) * W + x] = g, p[2 * size_t(H) * W + size_t(y) * W + x] = b;
  };
  for (int c = 0; c < n; ++c) {
    const Tensor& img = s.images[size_t(c)];
    const int h = int(img.size(1)), w = int(img.size(2));
    const int ox = pad + (c % cols) * (cell_w + pad) + (cell_w - w * scale) / 2;
    const int oy = pad + (c / cols) * (cell_h + pad) + (cell_h - h * scale) / 2;
    const uint8_t* q = img.data<uint8_t>();
    for (int y = 0; y < h * scale; ++y)
      for (int x = 0; x < w * scale; ++x) {
        const size_t k = size_t(y / scale) * w + size_t(x / scale);
        put(ox + x, oy + y, q[k], q[size_t(h * w) + k], q[2 * size_t(h * w) + k]);
      }
  }
  // BEV pixel (px, py) <-> ego (x, y): x = 40 - 0.2 (py + 0.5) (forward up), y = 40 - 0.2 (px + 0.5) (left left).
  const int bx0 = cams_w + pad, by0 = pad, gx0 = bx0 + bev;
  for (int y = 0; y < bev; ++y)
    for (int x = 0; x < bev; ++x) put(bx0 + x, by0 + y, 10, 10, 14);
  for (const LidarSweep& sw : s.sweeps)
    for (int64_t i = 0; i < sw.size(); ++i) {
      if (sw.ego_hit[size_t(i)]) continue;
      const float* q = &sw.points[size_t(i) * 5];
      const Vec3 e = sw.model.lidar_to_ego.apply({q[0], q[1], q[2]});
      const int px = int(std::floor((40 - e.y) / 0.2)), py = int(std::floor((40 - e.x) / 0.2));
      if (px < 0 || py < 0 || px >= bev || py >= bev) continue;
      const double t = clamp01((e.z + 1.0) / 6.4);  // height colour ramp over the ROI z range
      put(bx0 + px, by0 + py, uint8_t(255 * t), uint8_t(255 * (1 - std::abs(2 * t - 1))), uint8_t(255 * (1 - t)));
    }
  static const uint8_t kPalette[18][3] = {
      {0, 0, 0}, {255, 120, 50}, {255, 192, 203}, {255, 255, 0}, {0, 150, 245}, {0, 255, 255}, {255, 127, 0}, {255, 0, 0},
      {255, 240, 150}, {135, 60, 0}, {160, 32, 240}, {255, 0, 255}, {139, 137, 137}, {75, 0, 75}, {150, 240, 80},
      {230, 230, 250}, {0, 175, 0}, {10, 10, 14}};
  const OccupancyGT& g = *s.gt;
  for (int py = 0; py < bev; ++py)
    for (int px = 0; px < bev; ++px) {
      const double x = 40 - 0.2 * (py + 0.5), y = 40 - 0.2 * (px + 0.5);
      const int ix = int(std::floor((x - g.spec.x0) / g.spec.voxel)), iy = int(std::floor((y - g.spec.y0) / g.spec.voxel));
      uint8_t label = label::free;
      for (int iz = g.spec.nz - 1; iz >= 0; --iz) {
        const uint8_t l = g.semantics[size_t(g.spec.index(ix, iy, iz))];
        if (l != label::free) { label = l; break; }
      }
      const uint8_t* col = kPalette[std::min<int>(label, 17)];
      put(gx0 + px, by0 + py, col[0], col[1], col[2]);
    }
  return out;
}

}  // namespace vigt::synth

#include "data/frame.h"

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>

#include "data/data_error.h"
#include "data/image_io.h"

namespace vigt::data {
namespace {

using Json = nlohmann::ordered_json;  // keeps the file's key order (used for non-nuScenes cameras)
namespace fs = std::filesystem;

constexpr const char* kFormatPrefix = "vigt-nuscenes-frame-calib/";

// Field access that names the JSON path of what is missing or mistyped.
const Json& require(const Json& j, const char* key, const std::string& where, const std::string& file) {
  if (!j.is_object()) throw DataError(file, where + " is not a JSON object");
  auto it = j.find(key);
  if (it == j.end()) throw DataError(file, "missing field \"" + where + "." + key + "\"");
  return *it;
}

std::string require_string(const Json& j, const char* key, const std::string& where, const std::string& file) {
  const Json& v = require(j, key, where, file);
  if (!v.is_string()) throw DataError(file, "field \"" + where + "." + key + "\" is not a string");
  return v.get<std::string>();
}

std::string optional_string(const Json& j, const char* key) {
  auto it = j.find(key);
  return it != j.end() && it->is_string() ? it->get<std::string>() : std::string();
}

int64_t optional_int(const Json& j, const char* key, const std::string& where, const std::string& file) {
  auto it = j.find(key);
  if (it == j.end()) return 0;
  if (!it->is_number_integer()) throw DataError(file, "field \"" + where + "." + key + "\" is not an integer");
  return it->get<int64_t>();
}

// A rows x cols row-major nested list of finite numbers -> f64 tensor.
Tensor read_matrix(const Json& j, const char* key, int64_t rows, int64_t cols, const std::string& where,
                   const std::string& file) {
  const Json& m = require(j, key, where, file);
  const std::string name = "\"" + where + "." + key + "\"";
  const std::string want = std::to_string(rows) + "x" + std::to_string(cols);
  if (!m.is_array() || int64_t(m.size()) != rows) throw DataError(file, name + " is not a " + want + " matrix");
  Tensor t = empty({rows, cols}, DType::f64);
  double* out = t.data<double>();
  for (int64_t r = 0; r < rows; ++r) {
    const Json& row = m[size_t(r)];
    if (!row.is_array() || int64_t(row.size()) != cols) throw DataError(file, name + " is not a " + want + " matrix");
    for (int64_t c = 0; c < cols; ++c) {
      const Json& v = row[size_t(c)];
      if (!v.is_number()) throw DataError(file, name + " holds a non-number at [" + std::to_string(r) + "][" + std::to_string(c) + "]");
      const double x = v.get<double>();
      if (!std::isfinite(x)) throw DataError(file, name + " holds a non-finite value");
      out[r * cols + c] = x;
    }
  }
  return t;
}

Tensor read_rigid(const Json& j, const char* key, const std::string& where, const std::string& file) {
  Tensor t = read_matrix(j, key, 4, 4, where, file);
  const std::string problem = rigid_problem(t);
  if (!problem.empty()) throw DataError(file, "\"" + where + "." + key + "\" is not a rigid transform: " + problem);
  return t;
}

Tensor read_intrinsics(const Json& j, const std::string& where, const std::string& file) {
  Tensor k = read_matrix(j, "K", 3, 3, where, file);
  const double* m = k.data<double>();
  const std::string name = "\"" + where + ".K\"";
  if (!(m[0] > 0 && m[4] > 0)) throw DataError(file, name + " needs positive focal lengths fx, fy");
  if (m[3] != 0 || m[6] != 0 || m[7] != 0 || m[8] != 1)
    throw DataError(file, name + " is not a pinhole intrinsic matrix (rows 2 and 3 must be (0, fy, cy) and (0, 0, 1))");
  return k;
}

Tensor matmul4(const Tensor& a, const Tensor& b) {
  Tensor c = zeros({4, 4}, DType::f64);
  const double* pa = a.data<double>();
  const double* pb = b.data<double>();
  double* pc = c.data<double>();
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) {
      double s = 0;
      for (int k = 0; k < 4; ++k) s += pa[i * 4 + k] * pb[k * 4 + j];
      pc[i * 4 + j] = s;
    }
  return c;
}

int64_t demo_rank(const std::string& channel) {
  const auto& order = demo_camera_order();
  auto it = std::find(order.begin(), order.end(), channel);
  return it == order.end() ? -1 : int64_t(it - order.begin());
}

struct LidarEntry {
  fs::path file;
  Tensor to_ego;
  int64_t num_points = -1;  // -1: not given
};

}  // namespace

std::string rigid_problem(const Tensor& transform, double tolerance) {
  if (transform.dtype() != DType::f64 || transform.shape() != Shape{4, 4}) return "expected an f64 [4, 4] tensor, got " + std::string(dtype_name(transform.dtype())) + " " + shape_str(transform.shape());
  const Tensor t = contiguous_copy(transform);
  const double* m = t.data<double>();
  for (int i = 0; i < 16; ++i)
    if (!std::isfinite(m[i])) return "non-finite entry";
  if (m[12] != 0 || m[13] != 0 || m[14] != 0 || m[15] != 1) return "bottom row is not (0, 0, 0, 1)";
  double worst = 0;
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b) {
      double dot = 0;
      for (int k = 0; k < 3; ++k) dot += m[k * 4 + a] * m[k * 4 + b];
      worst = std::max(worst, std::abs(dot - (a == b ? 1.0 : 0.0)));
    }
  if (worst > tolerance) {
    char buf[160];
    std::snprintf(buf, sizeof buf, "rotation block is not orthonormal (max |R^T R - I| = %.3g > %.1g)", worst, tolerance);
    return buf;
  }
  const double det = m[0] * (m[5] * m[10] - m[6] * m[9]) - m[1] * (m[4] * m[10] - m[6] * m[8]) +
                     m[2] * (m[4] * m[9] - m[5] * m[8]);
  if (det <= 0) return "rotation block is a reflection (det < 0)";
  return {};
}

Tensor rigid_inverse(const Tensor& transform) {
  const std::string problem = rigid_problem(transform, 1e-3);
  if (!problem.empty()) throw std::invalid_argument("data/frame.cpp rigid_inverse: " + problem);
  const Tensor t = contiguous_copy(transform);
  const double* m = t.data<double>();
  Tensor inv = zeros({4, 4}, DType::f64);
  double* o = inv.data<double>();
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) o[r * 4 + c] = m[c * 4 + r];
    o[r * 4 + 3] = -(m[0 * 4 + r] * m[3] + m[1 * 4 + r] * m[7] + m[2 * 4 + r] * m[11]);
  }
  o[15] = 1;
  return inv;
}

Tensor read_lidar_sweep(const fs::path& path) {
  const std::string name = path.string();
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) throw DataError(name, "LiDAR sweep file does not exist");
  const uintmax_t bytes = fs::file_size(path, ec);
  if (ec) throw DataError(name, "cannot read the size of the LiDAR sweep: " + ec.message());
  constexpr uintmax_t kRecord = 5 * sizeof(float);
  if (bytes == 0) throw DataError(name, "LiDAR sweep is empty (0 bytes, no points)");
  if (bytes % kRecord != 0)
    throw DataError(name, "LiDAR sweep size " + std::to_string(bytes) + " bytes is not a multiple of 20 (x,y,z,intensity,ring float32 per point)");
  const int64_t n = int64_t(bytes / kRecord);
  Tensor raw = empty({n, 5}, DType::f32);
  std::ifstream f(path, std::ios::binary);
  if (!f || !f.read(reinterpret_cast<char*>(raw.data<float>()), std::streamsize(bytes)))
    throw DataError(name, "short read of the LiDAR sweep");
  static_assert(std::endian::native == std::endian::little, "the .pcd.bin reader assumes a little-endian host");
  const float* v = raw.data<float>();
  static const char* kField[5] = {"x", "y", "z", "intensity", "ring"};
  for (int64_t i = 0; i < n * 5; ++i)
    if (!std::isfinite(v[i]))
      throw DataError(name, "point " + std::to_string(i / 5) + " has a non-finite " + kField[i % 5] + " (" +
                                std::to_string(v[i]) + ")");
  return raw;
}

std::vector<int64_t> rig_slots(const Frame& frame) {
  const int64_t C = int64_t(frame.cameras.size());
  std::vector<double> heading(static_cast<size_t>(C), 0.0);
  for (int64_t c = 0; c < C; ++c) {
    // The optical axis is the camera's +z; its ego-frame direction is the third column of R.
    const Tensor T = contiguous_copy(frame.cameras[size_t(c)].cam_to_ego);
    const double* m = T.data<double>();
    heading[size_t(c)] = std::atan2(m[1 * 4 + 2], m[0 * 4 + 2]);
  }
  const int64_t front = frame.front_camera_idx >= 0 ? frame.front_camera_idx : 0;
  std::vector<double> turn(static_cast<size_t>(C));
  for (int64_t c = 0; c < C; ++c) {
    double d = heading[size_t(c)] - heading[size_t(front)];
    while (d < 0) d += 2 * M_PI;
    while (d >= 2 * M_PI) d -= 2 * M_PI;
    turn[size_t(c)] = c == front ? -1.0 : d;  // the front camera first, even if another looks the same way
  }
  std::vector<int64_t> order(static_cast<size_t>(C)), slots(static_cast<size_t>(C));
  for (int64_t c = 0; c < C; ++c) order[size_t(c)] = c;
  std::stable_sort(order.begin(), order.end(), [&](int64_t a, int64_t b) { return turn[size_t(a)] < turn[size_t(b)]; });
  for (int64_t k = 0; k < C; ++k) slots[size_t(order[size_t(k)])] = k;
  return slots;
}

int64_t Frame::camera_index(const std::string& channel) const {
  for (size_t i = 0; i < cameras.size(); ++i)
    if (cameras[i].channel == channel) return int64_t(i);
  return -1;
}

Frame load_frame(const fs::path& dir, const LoadOptions& options) {
  const fs::path calib_path = dir / "calib.json";
  const std::string calib_name = calib_path.string();
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw DataError(dir.string(), "frame directory does not exist");
  if (!fs::is_regular_file(calib_path, ec)) throw DataError(calib_name, "calibration file does not exist");

  Json calib;
  {
    std::ifstream f(calib_path);
    if (!f) throw DataError(calib_name, "cannot open for reading");
    try {
      calib = Json::parse(f);
    } catch (const Json::exception& e) {  // parse_error, and out_of_range for a number like 1e999
      throw DataError(calib_name, std::string("not valid JSON: ") + e.what());
    }
  }
  if (!calib.is_object()) throw DataError(calib_name, "top level is not a JSON object");
  const std::string format = require_string(calib, "format", "calib", calib_name);
  if (format.rfind(kFormatPrefix, 0) != 0)
    throw DataError(calib_name, "unknown format \"" + format + "\" (expected " + kFormatPrefix + "N)");

  Frame frame;
  frame.dir = dir;
  frame.dataset = optional_string(calib, "dataset");
  frame.scene_name = optional_string(calib, "scene_name");
  frame.scene_token = optional_string(calib, "scene_token");
  frame.sample_token = optional_string(calib, "sample_token");
  frame.timestamp_us = optional_int(calib, "timestamp_us", "calib", calib_name);

  // --- LiDAR: "lidar" {...} (nuScenes, one sensor) or "lidars" [{...}, ...] (rigs with several;
  // each point keeps its own sensor as ray origin, domain.md 1.1).
  std::vector<LidarEntry> lidars;
  std::vector<const Json*> lidar_json;
  std::vector<std::string> lidar_where;
  if (auto it = calib.find("lidars"); it != calib.end()) {
    if (!it->is_array() || it->empty()) throw DataError(calib_name, "field \"calib.lidars\" is not a non-empty array");
    for (size_t i = 0; i < it->size(); ++i) {
      lidar_json.push_back(&(*it)[i]);
      lidar_where.push_back("lidars[" + std::to_string(i) + "]");
    }
  } else {
    lidar_json.push_back(&require(calib, "lidar", "calib", calib_name));
    lidar_where.push_back("lidar");
  }
  for (size_t i = 0; i < lidar_json.size(); ++i) {
    const Json& lj = *lidar_json[i];
    LidarEntry e;
    e.file = dir / require_string(lj, "file", lidar_where[i], calib_name);
    e.to_ego = read_rigid(lj, "T_lidar_to_ego", lidar_where[i], calib_name);
    if (lj.is_object() && lj.contains("num_points")) e.num_points = optional_int(lj, "num_points", lidar_where[i], calib_name);
    lidars.push_back(std::move(e));
  }
  frame.lidar_to_ego = lidars[0].to_ego;
  if (lidar_json[0]->is_object() && lidar_json[0]->contains("T_ego_to_global"))
    frame.ego_to_global = read_rigid(*lidar_json[0], "T_ego_to_global", lidar_where[0], calib_name);

  // --- cameras
  const Json& cams = require(calib, "cameras", "calib", calib_name);
  if (!cams.is_object() || cams.empty()) throw DataError(calib_name, "field \"calib.cameras\" is not a non-empty object");
  std::vector<std::string> file_order;  // calib "camera_order" first, then any others in file order
  if (auto it = calib.find("camera_order"); it != calib.end() && it->is_array())
    for (const Json& c : *it)
      if (c.is_string() && cams.contains(c.get<std::string>())) file_order.push_back(c.get<std::string>());
  for (auto it = cams.begin(); it != cams.end(); ++it)
    if (std::find(file_order.begin(), file_order.end(), it.key()) == file_order.end()) file_order.push_back(it.key());
  // Demo order for the nuScenes channels (front index 1 with all six), the others after them.
  std::stable_sort(file_order.begin(), file_order.end(), [](const std::string& a, const std::string& b) {
    const int64_t ra = demo_rank(a), rb = demo_rank(b);
    return (ra < 0 ? INT64_MAX : ra) < (rb < 0 ? INT64_MAX : rb);
  });

  int64_t explicit_front = -1;
  const Tensor ego_to_lidar0 = rigid_inverse(lidars[0].to_ego);
  for (const std::string& channel : file_order) {
    const Json& cj = cams.at(channel);
    const std::string where = "cameras." + channel;
    CameraView cam;
    cam.channel = channel;
    cam.file = dir / require_string(cj, "file", where, calib_name);
    cam.intrinsics = read_intrinsics(cj, where, calib_name);
    cam.cam_to_ego = read_rigid(cj, "T_cam_to_ego", where, calib_name);
    if (cj.contains("T_lidar_to_cam"))
      cam.ego_to_cam = matmul4(read_rigid(cj, "T_lidar_to_cam", where, calib_name), ego_to_lidar0);
    else if (cj.contains("T_ego_to_cam"))
      cam.ego_to_cam = read_rigid(cj, "T_ego_to_cam", where, calib_name);
    else
      cam.ego_to_cam = rigid_inverse(cam.cam_to_ego);
    cam.timestamp_us = optional_int(cj, "timestamp_us", where, calib_name);
    const int64_t calib_w = optional_int(cj, "width", where, calib_name);
    const int64_t calib_h = optional_int(cj, "height", where, calib_name);
    if (options.load_images) {
      cam.image = decode_image(cam.file, options.jpeg_decoder);
      cam.height = cam.image.size(1);
      cam.width = cam.image.size(2);
      if ((calib_w && calib_w != cam.width) || (calib_h && calib_h != cam.height))
        throw DataError(cam.file.string(), "decoded image is " + std::to_string(cam.width) + "x" + std::to_string(cam.height) +
                                               " but calib.json says " + std::to_string(calib_w) + "x" + std::to_string(calib_h));
    } else {
      cam.width = calib_w;
      cam.height = calib_h;
    }
    if (auto it = cj.find("is_front"); it != cj.end()) {
      if (!it->is_boolean()) throw DataError(calib_name, "field \"" + where + ".is_front\" is not a boolean");
      if (it->get<bool>()) {
        if (explicit_front >= 0) throw DataError(calib_name, "more than one camera has \"is_front\": true");
        explicit_front = int64_t(frame.cameras.size());
      }
    }
    frame.cameras.push_back(std::move(cam));
  }
  // The front camera: an explicit "is_front", else the nuScenes CAM_FRONT, else the camera whose
  // optical axis (third column of its rotation) points most along ego +x.
  frame.front_camera_idx = explicit_front >= 0 ? explicit_front : frame.camera_index("CAM_FRONT");
  if (frame.front_camera_idx < 0) {
    double best = -2;
    for (size_t i = 0; i < frame.cameras.size(); ++i) {
      const double forward = frame.cameras[i].cam_to_ego.data<double>()[2];  // R[0][2]
      if (forward > best) best = forward, frame.front_camera_idx = int64_t(i);
    }
  }
  frame.cameras[size_t(frame.front_camera_idx)].is_front = true;

  // --- points: sensor -> ego in double, then the range and ego-box filters.
  std::vector<float> xyz, origins, intensity;
  std::vector<int32_t> ring;
  const double min_range2 = options.min_range * options.min_range;
  for (const LidarEntry& lidar : lidars) {
    const std::string name = lidar.file.string();
    const Tensor raw = read_lidar_sweep(lidar.file);
    const int64_t n = raw.size(0);
    if (lidar.num_points >= 0 && lidar.num_points != n)
      throw DataError(name, "holds " + std::to_string(n) + " points but calib.json says num_points = " + std::to_string(lidar.num_points));
    frame.counts.raw += n;
    const double* m = lidar.to_ego.data<double>();
    const float* v = raw.data<float>();
    xyz.reserve(xyz.size() + size_t(3 * n));
    for (int64_t i = 0; i < n; ++i) {
      const double x = v[5 * i], y = v[5 * i + 1], z = v[5 * i + 2];
      if (x * x + y * y + z * z < min_range2) { ++frame.counts.near_range; continue; }
      const double ex = m[0] * x + m[1] * y + m[2] * z + m[3];
      const double ey = m[4] * x + m[5] * y + m[6] * z + m[7];
      const double ez = m[8] * x + m[9] * y + m[10] * z + m[11];
      if (options.drop_ego_box && options.ego_box.contains(ex, ey)) { ++frame.counts.ego_box; continue; }
      xyz.insert(xyz.end(), {float(ex), float(ey), float(ez)});
      origins.insert(origins.end(), {float(m[3]), float(m[7]), float(m[11])});
      intensity.push_back(v[5 * i + 3]);
      const float r = v[5 * i + 4];
      if (!(r >= 0.0f && r < 65536.0f))  // a ring index; also keeps the int conversion defined
        throw DataError(name, "point " + std::to_string(i) + " has ring index " + std::to_string(r) + " outside [0, 65536)");
      ring.push_back(int32_t(r));
    }
  }
  const int64_t kept = int64_t(intensity.size());
  frame.counts.kept = kept;
  if (kept == 0)
    throw DataError(lidars[0].file.string(), "no LiDAR point is left after the range (< " + std::to_string(options.min_range) +
                                                 " m) and ego-box filters (" + std::to_string(frame.counts.raw) + " read)");
  frame.points = from_buffer(xyz.data(), {kept, 3});
  frame.ray_origins = from_buffer(origins.data(), {kept, 3});
  frame.intensity = from_buffer(intensity.data(), {kept});
  frame.ring = from_buffer(ring.data(), {kept});
  return frame;
}

}  // namespace vigt::data

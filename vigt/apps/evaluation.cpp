#include "vigt/apps/evaluation.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>

#include "autograd/ops/ops.h"
#include "data/preprocess.h"
#include "data/synth/npz.h"
#include "data/synth/sample.h"
#include "tensor/safetensors.h"
#include "vigt/apps/checkpoint.h"

namespace vigt::apps {

namespace fs = std::filesystem;

std::vector<int64_t> select_rays(const data::Frame& frame, const EvalOptions& opt) {
  const int64_t n = frame.points.defined() ? frame.points.size(0) : 0;
  const float* p = n ? frame.points.data<float>() : nullptr;
  const float* o = n ? frame.ray_origins.data<float>() : nullptr;
  std::vector<int64_t> valid;
  for (int64_t i = 0; i < n; ++i) {
    bool inside = true;
    for (int a = 0; a < 3; ++a) inside = inside && p[3 * i + a] > opt.rays.roi.min[size_t(a)] && p[3 * i + a] < opt.rays.roi.max[size_t(a)];
    if (!inside || opt.rays.ego_box.contains(p[3 * i], p[3 * i + 1])) continue;
    const double dx = p[3 * i] - o[3 * i], dy = p[3 * i + 1] - o[3 * i + 1], dz = p[3 * i + 2] - o[3 * i + 2];
    if (std::sqrt(dx * dx + dy * dy + dz * dz) < std::max(opt.min_range, 1e-6)) continue;
    valid.push_back(i);
  }
  if (opt.max_rays <= 0 || int64_t(valid.size()) <= opt.max_rays) return valid;
  std::vector<int64_t> out(size_t(opt.max_rays));
  for (int64_t k = 0; k < opt.max_rays; ++k) out[size_t(k)] = valid[size_t(k * int64_t(valid.size()) / opt.max_rays)];
  return out;
}

std::vector<uint8_t> camera_visible(const data::Frame& frame, const float* pts, int64_t n) {
  std::vector<uint8_t> vis(size_t(std::max<int64_t>(n, 0)), 0);
  for (const data::CameraView& cam : frame.cameras) {
    if (!cam.ego_to_cam.defined() || !cam.intrinsics.defined())
      throw std::invalid_argument(frame.dir.string() + ": camera " + cam.channel + " has no calibration for the visibility mask");
    if (cam.ego_to_cam.numel() != 16 || cam.intrinsics.numel() != 9 || cam.ego_to_cam.dtype() != DType::f64 || cam.intrinsics.dtype() != DType::f64)
      throw std::invalid_argument(frame.dir.string() + ": camera " + cam.channel + ": ego_to_cam must be f64 [4, 4] and intrinsics f64 [3, 3]");
    const Tensor T = contiguous_copy(cam.ego_to_cam), K = contiguous_copy(cam.intrinsics);
    const double* t = T.data<double>();
    const double* k = K.data<double>();
    for (int64_t i = 0; i < n; ++i) {
      if (vis[size_t(i)]) continue;
      const double x = pts[3 * i], y = pts[3 * i + 1], z = pts[3 * i + 2];
      const double cx = t[0] * x + t[1] * y + t[2] * z + t[3];
      const double cy = t[4] * x + t[5] * y + t[6] * z + t[7];
      const double cz = t[8] * x + t[9] * y + t[10] * z + t[11];
      if (!(cz > 1e-6)) continue;
      const double u = (k[0] * cx + k[1] * cy) / cz + k[2], v = k[4] * cy / cz + k[5];
      vis[size_t(i)] = u >= 0 && v >= 0 && u < double(cam.width) && v < double(cam.height);
    }
  }
  return vis;
}

std::vector<uint8_t> voxel_score_mask(const data::Occ3DLabels& gt, const eval::VoxelGrid& g, const eval::EgoBoxZero& ego) {
  std::vector<uint8_t> m(gt.mask_camera.size());
  for (int64_t i = 0; i < g.nx; ++i)
    for (int64_t j = 0; j < g.ny; ++j) {
      const double x = g.origin[0] + (double(i) + 0.5) * g.voxel, y = g.origin[1] + (double(j) + 0.5) * g.voxel;
      const bool in_ego = ego.contains(x, y);
      for (int64_t k = 0; k < g.nz; ++k) {
        const size_t v = size_t(g.index(i, j, k));
        m[v] = gt.mask_camera[v] && !in_ego;
      }
    }
  return m;
}

FrameMetrics evaluate_frame(const eval::LogitField& field, const data::Frame& frame, const SampleInfo& info,
                            const data::Occ3DLabels* gt, const EvalOptions& opt, FrameOutputs* outputs) {
  const auto t0 = std::chrono::steady_clock::now();
  FrameMetrics m;
  m.info = info;
  const eval::VoxelGrid& grid = opt.voxels.grid;
  if (gt && (gt->shape[0] != grid.nx || gt->shape[1] != grid.ny || gt->shape[2] != grid.nz))
    throw std::invalid_argument(info.name + ": ground truth grid does not match the evaluation grid");
  // Rays: origin = the sensor, direction = towards the return, GT range = the distance.
  const std::vector<int64_t> sel = select_rays(frame, opt);
  const int64_t n = int64_t(sel.size());
  std::vector<float> o(size_t(3 * n)), d(size_t(3 * n)), gt_pts(size_t(3 * n)), gt_range(static_cast<size_t>(n));
  if (n) {
    const float* P = frame.points.data<float>();
    const float* O = frame.ray_origins.data<float>();
    for (int64_t r = 0; r < n; ++r) {
      const int64_t i = sel[size_t(r)];
      double len = 0;
      for (int a = 0; a < 3; ++a) {
        o[size_t(3 * r + a)] = O[3 * i + a];
        d[size_t(3 * r + a)] = P[3 * i + a] - O[3 * i + a];
        gt_pts[size_t(3 * r + a)] = P[3 * i + a];
        len += double(d[size_t(3 * r + a)]) * d[size_t(3 * r + a)];
      }
      gt_range[size_t(r)] = float(std::sqrt(len));
    }
  }
  eval::RayResult rr = eval::render_rays(field, o.data(), d.data(), n, opt.rays);
  m.queries += rr.queries;
  std::vector<float> pred_pts(size_t(3 * n));
  eval::RunningMean opacity;
  for (int64_t r = 0; r < n; ++r) {
    for (int a = 0; a < 3; ++a)
      pred_pts[size_t(3 * r + a)] = o[size_t(3 * r + a)] + d[size_t(3 * r + a)] / gt_range[size_t(r)] * rr.depth[size_t(r)];
    opacity.add(rr.opacity[size_t(r)]);
  }
  m.rays = n;
  m.mean_opacity = opacity.mean();
  m.absrel = eval::abs_rel(rr.depth.data(), gt_range.data(), n, opt.min_range);
  m.depth_bias = eval::depth_bias(rr.depth.data(), gt_range.data(), n, opt.min_range);
  m.chamfer = eval::chamfer_distance(pred_pts.data(), n, gt_pts.data(), n);
  // Ground height: the synthetic GT's surface, else from the ground-class voxels, else z = 0.
  std::vector<float> gh;
  if (gt) gh = !gt->ground_height.empty() ? gt->ground_height : eval::ground_height_from_semantics(gt->semantics, grid, 0.0f);
  else gh.assign(size_t(grid.nx * grid.ny), 0.0f);
  const std::vector<uint8_t> obj = eval::object_rays(gt_pts.data(), n, gh, grid, opt.ground_margin);
  std::vector<float> op, og, od, orr;
  for (int64_t r = 0; r < n; ++r)
    if (obj[size_t(r)]) {
      op.insert(op.end(), pred_pts.begin() + 3 * r, pred_pts.begin() + 3 * r + 3);
      og.insert(og.end(), gt_pts.begin() + 3 * r, gt_pts.begin() + 3 * r + 3);
      od.push_back(rr.depth[size_t(r)]);
      orr.push_back(gt_range[size_t(r)]);
    }
  m.object_rays = int64_t(od.size());
  m.absrel_object = eval::abs_rel(od.data(), orr.data(), m.object_rays, opt.min_range);
  m.chamfer_object = eval::chamfer_distance(op.data(), m.object_rays, og.data(), m.object_rays);
  // Mask b: the same metrics on the rays whose GT return a camera sees (both clouds restricted to
  // those rays, as for the object rays).
  {
    const std::vector<uint8_t> vis = camera_visible(frame, gt_pts.data(), n);
    std::vector<float> vp, vg, vd, vr;
    for (int64_t r = 0; r < n; ++r)
      if (vis[size_t(r)]) {
        vp.insert(vp.end(), pred_pts.begin() + 3 * r, pred_pts.begin() + 3 * r + 3);
        vg.insert(vg.end(), gt_pts.begin() + 3 * r, gt_pts.begin() + 3 * r + 3);
        vd.push_back(rr.depth[size_t(r)]);
        vr.push_back(gt_range[size_t(r)]);
      }
    m.visible_rays = int64_t(vd.size());
    m.absrel_visible = eval::abs_rel(vd.data(), vr.data(), m.visible_rays, opt.min_range);
    m.chamfer_visible = eval::chamfer_distance(vp.data(), m.visible_rays, vg.data(), m.visible_rays);
  }
  std::vector<uint8_t> pred;
  if (gt && opt.voxels_enabled) {
    const std::vector<uint8_t> mask = voxel_score_mask(*gt, grid, opt.voxels.ego_box);
    eval::VoxelResult vr = eval::render_voxels(field, opt.voxels, mask.data());
    m.queries += vr.queries;
    const std::vector<uint8_t> occ = eval::occupied_from_semantics(gt->semantics);
    m.voxels = eval::voxel_counts(vr.occupied.data(), occ.data(), mask.data(), grid.size());
    std::vector<uint8_t> ng = eval::non_ground_voxels(gt->semantics, gh, grid, opt.ground_margin);
    for (size_t v = 0; v < ng.size(); ++v) ng[v] = ng[v] && mask[v];
    m.voxels_nonground = eval::voxel_counts(vr.occupied.data(), occ.data(), ng.data(), grid.size());
    m.has_voxels = true;
    pred = std::move(vr.occupied);
  }
  if (outputs) {
    outputs->rendered_points = std::move(pred_pts);
    outputs->gt_points = std::move(gt_pts);
    outputs->rendered_depth = std::move(rr.depth);
    outputs->gt_range = std::move(gt_range);
    outputs->predicted_voxels = std::move(pred);
  }
  m.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return m;
}

namespace {

data::Occ3DLabels labels_from_synth(const synth::OccupancyGT& g) {
  data::Occ3DLabels L;
  L.shape = {g.spec.nx, g.spec.ny, g.spec.nz};
  L.semantics = g.semantics;
  L.mask_lidar = g.mask_lidar;
  L.mask_camera = g.mask_camera;
  L.ground_height = g.ground_height;
  return L;
}

}  // namespace

EvalSource::EvalSource(const std::string& spec) : spec_(spec) {
  if (spec.rfind("synth:", 0) == 0) {
    synth_ = true;
    synth_spec_ = parse_synth_spec(spec);
    return;
  }
  folder_ = open_source(spec);
  root_ = spec;
}

int64_t EvalSource::size() const { return synth_ ? synth_spec_.scenes : folder_->size(); }

SampleInfo EvalSource::info(int64_t i) const {
  if (!synth_) return folder_->info(i);
  SampleInfo s{synth::scene_name(i), synth::family_name(synth::family_of(i)), synth::split_name(synth::split_of(i))};
  if (!synth_spec_.family.empty() && s.family != synth_spec_.family) s.split = "excluded";  // as the training source
  return s;
}

data::Frame EvalSource::frame(int64_t i, std::optional<data::Occ3DLabels>* gt) const {
  if (synth_) {
    synth::SynthConfig cfg = synth_spec_.config;
    cfg.ground_truth = gt ? synth::SynthConfig::GroundTruth::always : synth::SynthConfig::GroundTruth::never;
    synth::SynthSample s = synth::generate_sample(synth_spec_.seed, i, cfg);
    if (gt) *gt = s.gt ? std::optional(labels_from_synth(*s.gt)) : std::nullopt;
    return std::move(s.frame);
  }
  const fs::path root(root_);
  const fs::path dir = fs::exists(root / "calib.json") ? root : root / folder_->info(i).name;
  if (gt) {
    gt->reset();
    for (const char* name : {"labels.npz", "occupancy.npz"})
      if (fs::exists(dir / name)) { *gt = data::read_occ3d_labels(dir / name); break; }
  }
  return folder_->frame(i);
}

std::vector<int64_t> EvalSource::indices(const std::string& splits) const {
  std::vector<std::string> want;
  std::stringstream ss(splits);
  for (std::string s; std::getline(ss, s, ',');) want.push_back(s);
  std::vector<int64_t> out;
  for (int64_t i = 0; i < size(); ++i)
    for (const auto& w : want)
      if (w == "all" || info(i).split == w) { out.push_back(i); break; }
  if (out.empty())
    for (int64_t i = 0; i < size(); ++i) out.push_back(i);
  return out;
}

void Aggregate::add(const FrameMetrics& m) {
  ++frames;
  absrel.add(m.absrel);
  chamfer.add(m.chamfer.chamfer);
  accuracy.add(m.chamfer.accuracy);
  completeness.add(m.chamfer.completeness);
  absrel_object.add(m.absrel_object);
  chamfer_object.add(m.chamfer_object.chamfer);
  absrel_visible.add(m.absrel_visible);
  chamfer_visible.add(m.chamfer_visible.chamfer);
  if (m.rays > 0) visible_fraction.add(double(m.visible_rays) / double(m.rays));
  opacity.add(m.mean_opacity);
  rays_short.add(m.depth_bias.short_fraction);
  rays_long.add(m.depth_bias.long_fraction);
  if (m.has_voxels) {
    ++voxel_frames;
    f1.add(m.voxels.f1());
    iou.add(m.voxels.iou());
    f1_nonground.add(m.voxels_nonground.f1());
    iou_nonground.add(m.voxels_nonground.iou());
    pooled += m.voxels;
    pooled_nonground += m.voxels_nonground;
  }
}

void EvalReport::add(const FrameMetrics& m) {
  if (!by_family.count(m.info.family)) families.push_back(m.info.family);
  by_family[m.info.family].add(m);
  overall.add(m);
  frames.push_back(m);
}

namespace {

std::string num(double v, int prec) {
  if (!std::isfinite(v)) return "-";
  char b[64];
  std::snprintf(b, sizeof b, "%.*f", prec, v);
  return b;
}

std::string pad(const std::string& s, size_t w) { return s.size() >= w ? s : s + std::string(w - s.size(), ' '); }
std::string rpad(const std::string& s, size_t w) { return s.size() >= w ? s : std::string(w - s.size(), ' ') + s; }

nlohmann::json jnum(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); }

}  // namespace

std::string format_tables(const EvalReport& r, const std::string& method) {
  std::ostringstream os;
  std::vector<std::pair<std::string, const Aggregate*>> cols;
  for (const auto& f : r.families) cols.push_back({f, &r.by_family.at(f)});
  cols.push_back({"overall", &r.overall});
  const size_t mw = std::max<size_t>(12, method.size() + 2);
  os << "Table 2 (pointmap estimation): AbsRel and CD (m) along LiDAR rays, per rig family\n"
     << "(all in-ROI rays; objects: returns >= 0.6 m above the ground; visible: returns inside a camera image;\n"
     << " short/long: the fractions of all rays rendered shorter than 0.8x / longer than 1.2x their range)\n";
  os << pad("Method", mw);
  for (const auto& c : cols) os << " | " << pad(c.first, 17);
  os << "\n" << pad("", mw);
  for (size_t i = 0; i < cols.size(); ++i) os << " | " << pad("AbsRel    CD", 17);
  os << "\n" << std::string(mw + cols.size() * 20, '-') << "\n" << pad(method, mw);
  for (const auto& c : cols) os << " | " << rpad(num(c.second->absrel.mean(), 3), 6) << "  " << rpad(num(c.second->chamfer.mean(), 3), 7) << "  ";
  os << "\n" << pad("  objects", mw);
  for (const auto& c : cols) os << " | " << rpad(num(c.second->absrel_object.mean(), 3), 6) << "  " << rpad(num(c.second->chamfer_object.mean(), 3), 7) << "  ";
  os << "\n" << pad("  visible", mw);
  for (const auto& c : cols) os << " | " << rpad(num(c.second->absrel_visible.mean(), 3), 6) << "  " << rpad(num(c.second->chamfer_visible.mean(), 3), 7) << "  ";
  os << "\n" << pad("  short/long", mw);  // the fractions of rays rendered short / long (eval::depth_bias)
  for (const auto& c : cols) os << " | " << rpad(num(c.second->rays_short.mean(), 3), 6) << "  " << rpad(num(c.second->rays_long.mean(), 3), 7) << "  ";
  os << "\n" << pad("  frames", mw);
  for (const auto& c : cols) os << " | " << pad(std::to_string(c.second->frames), 17);
  os << "\n\nTable 1 (binary occupancy inside mask_camera): per-frame mean F1 / IoU (pooled in brackets)\n";
  os << pad("Method", mw) << " | " << pad("subset", 10);
  for (const auto& c : cols) os << " | " << pad(c.first, 28);
  os << "\n" << std::string(mw + 13 + cols.size() * 31, '-') << "\n";
  for (int ng = 0; ng < 2; ++ng) {
    os << pad(ng ? "" : method, mw) << " | " << pad(ng ? "non-ground" : "all", 10);
    for (const auto& c : cols) {
      const Aggregate& a = *c.second;
      const auto& pooled = ng ? a.pooled_nonground : a.pooled;
      const std::string cell = num((ng ? a.f1_nonground : a.f1).mean(), 4) + " / " + num((ng ? a.iou_nonground : a.iou).mean(), 4) +
                               " [" + num(pooled.f1(), 3) + "/" + num(pooled.iou(), 3) + "]";
      os << " | " << pad(a.voxel_frames ? cell : "- (no GT)", 28);
    }
    os << "\n";
  }
  return os.str();
}

std::string report_json(const EvalReport& r, bool include_frames) {
  nlohmann::json j;
  auto put = [&](const std::string& key, auto get) {
    nlohmann::json m;
    for (const auto& f : r.families) m[f] = jnum(get(r.by_family.at(f)));
    m["overall"] = jnum(get(r.overall));
    j[key] = m;
  };
  put("absrel", [](const Aggregate& a) { return a.absrel.mean(); });
  put("chamfer", [](const Aggregate& a) { return a.chamfer.mean(); });
  put("accuracy", [](const Aggregate& a) { return a.accuracy.mean(); });
  put("completeness", [](const Aggregate& a) { return a.completeness.mean(); });
  put("f1", [](const Aggregate& a) { return a.f1.mean(); });
  put("iou", [](const Aggregate& a) { return a.iou.mean(); });
  put("f1_pooled", [](const Aggregate& a) { return a.pooled.f1(); });
  put("iou_pooled", [](const Aggregate& a) { return a.pooled.iou(); });
  put("f1_nonground", [](const Aggregate& a) { return a.f1_nonground.mean(); });
  put("iou_nonground", [](const Aggregate& a) { return a.iou_nonground.mean(); });
  put("f1_nonground_pooled", [](const Aggregate& a) { return a.pooled_nonground.f1(); });
  put("iou_nonground_pooled", [](const Aggregate& a) { return a.pooled_nonground.iou(); });
  put("absrel_object", [](const Aggregate& a) { return a.absrel_object.mean(); });
  put("chamfer_object", [](const Aggregate& a) { return a.chamfer_object.mean(); });
  put("absrel_nonground", [](const Aggregate& a) { return a.absrel_object.mean(); });   // alias: object rays
  put("chamfer_nonground", [](const Aggregate& a) { return a.chamfer_object.mean(); }); // alias: object rays
  put("absrel_visible", [](const Aggregate& a) { return a.absrel_visible.mean(); });
  put("chamfer_visible", [](const Aggregate& a) { return a.chamfer_visible.mean(); });
  put("visible_fraction", [](const Aggregate& a) { return a.visible_fraction.mean(); });
  put("mean_opacity", [](const Aggregate& a) { return a.opacity.mean(); });
  put("rays_short", [](const Aggregate& a) { return a.rays_short.mean(); });
  put("rays_long", [](const Aggregate& a) { return a.rays_long.mean(); });
  put("frames", [](const Aggregate& a) { return double(a.frames); });
  if (include_frames) {
    nlohmann::json rows = nlohmann::json::array();
    for (const auto& m : r.frames)
      rows.push_back({{"name", m.info.name}, {"family", m.info.family}, {"split", m.info.split}, {"rays", m.rays},
                      {"object_rays", m.object_rays}, {"absrel", jnum(m.absrel)}, {"chamfer", jnum(m.chamfer.chamfer)},
                      {"absrel_object", jnum(m.absrel_object)}, {"chamfer_object", jnum(m.chamfer_object.chamfer)},
                      {"visible_rays", m.visible_rays}, {"absrel_visible", jnum(m.absrel_visible)},
                      {"chamfer_visible", jnum(m.chamfer_visible.chamfer)},
                      {"rays_short", jnum(m.depth_bias.short_fraction)}, {"rays_long", jnum(m.depth_bias.long_fraction)},
                      {"f1", m.has_voxels ? jnum(m.voxels.f1()) : nullptr}, {"iou", m.has_voxels ? jnum(m.voxels.iou()) : nullptr},
                      {"f1_nonground", m.has_voxels ? jnum(m.voxels_nonground.f1()) : nullptr},
                      {"iou_nonground", m.has_voxels ? jnum(m.voxels_nonground.iou()) : nullptr},
                      {"mean_opacity", jnum(m.mean_opacity)}, {"queries", m.queries}, {"seconds", m.seconds}});
    j["per_frame"] = rows;
  }
  return j.dump(2);
}

std::unique_ptr<model::ViGT> load_model(const std::string& weights_in, const std::string& config_path) {
  std::string weights = weights_in;
  if (fs::is_directory(weights)) {
    const auto list = list_checkpoints(weights);
    if (list.empty()) throw std::runtime_error(weights + ": no checkpoint (ckpt-*.safetensors) in this folder");
    weights = list.back().string();
  }
  SafetensorsFile f = SafetensorsFile::open(weights);
  model::ViGTConfig cfg;
  if (!config_path.empty()) {
    cfg = model::ViGTConfig::from_file(config_path);
  } else {
    auto it = f.metadata().find("model_config");
    if (it == f.metadata().end())
      throw std::runtime_error(weights + ": no 'model_config' in the metadata (not a vigt-train checkpoint); pass --config");
    cfg = model::ViGTConfig::from_json_text(it->second, weights + " [model_config]");
  }
  auto m = std::make_unique<model::ViGT>(cfg, 0);
  std::map<std::string, Tensor> w;
  for (const auto& n : f.names()) {
    if (n.rfind("optim/", 0) == 0) continue;
    w[n.rfind("model/", 0) == 0 ? n.substr(6) : n] = f.get(n);
  }
  m->load_state_dict(w, weights);
  m->eval();
  return m;
}

model::CameraSet frame_cameras(const data::Frame& frame, int64_t short_side, int64_t drop_last) {
  data::ImagePreprocessor pre(short_side);
  std::vector<int64_t> keep;
  for (int64_t c = 0; c < int64_t(frame.cameras.size()); ++c) keep.push_back(c);
  for (int64_t k = 0; k < drop_last; ++k) {
    // Remove the last non-front camera still kept.
    for (size_t i = keep.size(); i-- > 0;)
      if (keep[i] != frame.front_camera_idx) { keep.erase(keep.begin() + std::ptrdiff_t(i)); break; }
  }
  model::CameraSet cams;
  const std::vector<int64_t> slots = data::rig_slots(frame);
  for (int64_t c : keep) {
    if (c == frame.front_camera_idx) cams.front_index = int64_t(cams.images.size());
    if (!frame.cameras[size_t(c)].image.defined()) throw std::runtime_error(frame.dir.string() + ": camera images were not loaded");
    cams.images.push_back(pre(frame.cameras[size_t(c)].image));
    cams.slots.push_back(slots[size_t(c)]);
  }
  return cams;
}

void write_predicted_labels(const std::string& path, const std::vector<uint8_t>& occ, const data::Occ3DLabels* gt) {
  const int64_t X = gt ? gt->shape[0] : 200, Y = gt ? gt->shape[1] : 200, Z = gt ? gt->shape[2] : 16;
  if (int64_t(occ.size()) != X * Y * Z) throw std::invalid_argument(path + ": voxel count does not match the grid");
  synth::NpyArray sem{"semantics", "|u1", {X, Y, Z}, {}}, ml{"mask_lidar", "|u1", {X, Y, Z}, {}}, mc{"mask_camera", "|u1", {X, Y, Z}, {}};
  sem.data.resize(occ.size());
  for (size_t i = 0; i < occ.size(); ++i) sem.data[i] = occ[i] ? 0 : eval::kFreeLabel;
  ml.data = gt ? gt->mask_lidar : std::vector<uint8_t>(occ.size(), 1);
  mc.data = gt ? gt->mask_camera : std::vector<uint8_t>(occ.size(), 1);
  synth::write_npz(path, {sem, ml, mc});
}

}  // namespace vigt::apps

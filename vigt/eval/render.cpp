#include "vigt/eval/render.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace vigt::eval {

namespace {

// softplus(x) = log(1 + e^x) without overflow for large |x|.
double softplus(double x) { return x > 0 ? x + std::log1p(std::exp(-x)) : std::log1p(std::exp(x)); }

uint64_t splitmix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

// Calls the field on n points in pieces of at most `chunk` (the field sees bounded batches).
void eval_field(const LogitField& field, const float* pts, int64_t n, float* logits, int64_t chunk) {
  for (int64_t s = 0; s < n; s += chunk) field(pts + 3 * s, std::min(chunk, n - s), logits + s);
}

constexpr double kFloatEps = 1.1920928955078125e-07;  // nerfacc's eps: float32 machine epsilon

}  // namespace

const char* depth_mode_name(DepthMode mode) {
  switch (mode) {
    case DepthMode::normalized: return "normalized";
    case DepthMode::unnormalized: return "eq3";
    case DepthMode::background_at_exit: return "exit";
  }
  return "?";
}

DepthMode parse_depth_mode(const std::string& name) {
  if (name == "normalized") return DepthMode::normalized;
  if (name == "eq3" || name == "unnormalized") return DepthMode::unnormalized;
  if (name == "exit" || name == "background_at_exit") return DepthMode::background_at_exit;
  throw std::invalid_argument("depth mode '" + name + "': expected normalized, eq3 or exit");
}

bool ray_box(const double o[3], const double d[3], const Roi& roi, double& t0, double& t1) {
  t0 = -std::numeric_limits<double>::infinity();
  t1 = std::numeric_limits<double>::infinity();
  for (int a = 0; a < 3; ++a) {
    if (d[a] == 0.0) {
      if (o[a] < roi.min[a] || o[a] > roi.max[a]) return false;
      continue;
    }
    double ta = (roi.min[a] - o[a]) / d[a], tb = (roi.max[a] - o[a]) / d[a];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
  return t0 <= t1;
}

RayResult render_rays(const LogitField& field, const float* origins, const float* dirs, int64_t n,
                      const RayOptions& opt) {
  if (!(opt.step > 0)) throw std::invalid_argument("render_rays: step must be > 0");
  if (opt.chunk < 1) throw std::invalid_argument("render_rays: chunk must be >= 1");
  if (opt.stop_transmittance < 0 || opt.stop_transmittance >= 1)
    throw std::invalid_argument("render_rays: stop_transmittance must be in [0, 1)");
  struct Ray {
    double o[3], d[3];
    int64_t k_next = 0, k_last = -1;  // samples k_next..k_last remain
    double t_exit = 0;
    double S = 0;                     // -log T: sum of softplus(logit) over the samples so far
    double sw = 0, stw = 0, rgb[3] = {0, 0, 0};
  };
  const double S_stop = opt.stop_transmittance > 0 ? -std::log(opt.stop_transmittance) : std::numeric_limits<double>::infinity();
  std::vector<Ray> rays(size_t(std::max<int64_t>(n, 0)));
  std::vector<int64_t> active;
  active.reserve(rays.size());
  for (int64_t r = 0; r < n; ++r) {
    Ray& ray = rays[size_t(r)];
    double len = 0;
    for (int a = 0; a < 3; ++a) {
      ray.o[a] = origins[3 * r + a];
      ray.d[a] = dirs[3 * r + a];
      len += ray.d[a] * ray.d[a];
    }
    len = std::sqrt(len);
    if (!(len > 0) || !std::isfinite(len)) throw std::invalid_argument("render_rays: ray " + std::to_string(r) + " has a zero or non-finite direction");
    for (double& c : ray.d) c /= len;
    double t0, t1;
    if (!ray_box(ray.o, ray.d, opt.roi, t0, t1)) continue;
    const double t_in = std::max(t0, 0.0);
    if (t1 <= t_in) continue;
    // First k with (k + 1/2) step >= t_in; last k with (k + 1/2) step < t1 (nerfacc's rule).
    int64_t k0 = int64_t(std::ceil(t_in / opt.step - 0.5));
    while ((double(k0) + 0.5) * opt.step < t_in) ++k0;
    int64_t k1 = int64_t(std::ceil(t1 / opt.step - 0.5)) - 1;
    while ((double(k1 + 1) + 0.5) * opt.step < t1) ++k1;
    while (k1 >= k0 && (double(k1) + 0.5) * opt.step >= t1) --k1;
    ray.t_exit = t1;
    ray.k_next = k0;
    ray.k_last = k1;
    if (k1 >= k0) active.push_back(r);
  }
  RayResult out;
  out.depth.assign(rays.size(), 0.0f);
  out.opacity.assign(rays.size(), 0.0f);
  out.t_exit.resize(rays.size());
  for (size_t r = 0; r < rays.size(); ++r) out.t_exit[r] = float(rays[r].t_exit);
  if (opt.height_colour) out.rgb.assign(rays.size() * 3, 0.0f);

  // Round buffers, sized once: at most max(chunk, active rays) samples per round.
  const size_t cap = size_t(std::max<int64_t>(opt.chunk, int64_t(active.size())));
  std::vector<float> pts, logits;
  std::vector<int64_t> sample_slot;  // per sample: index into pts/logits, or -1 (ego box: alpha 0)
  std::vector<int64_t> first_sample(active.size() + 1);
  pts.reserve(3 * cap);
  logits.reserve(cap);
  sample_slot.reserve(cap);
  std::vector<int64_t> still;
  still.reserve(active.size());
  while (!active.empty()) {
    // Samples per ray this round: fill about one chunk, capped so an early stop wastes little.
    const int64_t seg = std::clamp<int64_t>(opt.chunk / int64_t(active.size()), 1, 256);
    pts.clear();
    sample_slot.clear();
    first_sample.resize(active.size() + 1);
    for (size_t a = 0; a < active.size(); ++a) {
      const Ray& ray = rays[size_t(active[a])];
      first_sample[a] = int64_t(sample_slot.size());
      const int64_t k_end = std::min(ray.k_last + 1, ray.k_next + seg);
      for (int64_t k = ray.k_next; k < k_end; ++k) {
        const double t = (double(k) + 0.5) * opt.step;
        const double p[3] = {ray.o[0] + t * ray.d[0], ray.o[1] + t * ray.d[1], ray.o[2] + t * ray.d[2]};
        if (opt.ego_box.contains(p[0], p[1])) { sample_slot.push_back(-1); continue; }
        sample_slot.push_back(int64_t(pts.size() / 3));
        pts.insert(pts.end(), {float(p[0]), float(p[1]), float(p[2])});
      }
    }
    first_sample[active.size()] = int64_t(sample_slot.size());
    const int64_t m = int64_t(pts.size() / 3);
    logits.resize(size_t(m));
    eval_field(field, pts.data(), m, logits.data(), opt.chunk);
    out.queries += m;
    still.clear();
    for (size_t a = 0; a < active.size(); ++a) {
      Ray& ray = rays[size_t(active[a])];
      bool done = false;
      int64_t k = ray.k_next;
      for (int64_t s = first_sample[a]; s < first_sample[a + 1] && !done; ++s, ++k) {
        const int64_t slot = sample_slot[size_t(s)];
        if (slot < 0) continue;  // alpha = 0: weight 0, transmittance unchanged
        const double l = logits[size_t(slot)];
        if (std::isnan(l)) throw std::runtime_error("render_rays: the occupancy field returned NaN");
        const double t = (double(k) + 0.5) * opt.step;
        const double w = std::exp(-softplus(-l) - ray.S);  // alpha_k T_k in log space
        ray.sw += w;
        ray.stw += w * t;
        if (opt.height_colour) {
          const double z = double(pts[size_t(3 * slot + 2)]);
          const auto c = turbo((z - opt.colour_z_min) / (opt.colour_z_max - opt.colour_z_min));
          for (int ch = 0; ch < 3; ++ch) ray.rgb[ch] += w * c[size_t(ch)];
        }
        ray.S += softplus(l);  // T_{k+1} = T_k (1 - alpha_k)
        if (ray.S > S_stop) done = true;
      }
      ray.k_next = k;
      if (!done && ray.k_next <= ray.k_last) still.push_back(active[a]);
    }
    active.swap(still);
  }
  for (size_t r = 0; r < rays.size(); ++r) {
    const Ray& ray = rays[r];
    if (ray.k_last < 0 && ray.t_exit == 0) continue;  // missed the ROI
    double d = 0;
    switch (opt.mode) {
      case DepthMode::normalized: d = ray.stw / std::max(ray.sw, kFloatEps); break;
      case DepthMode::unnormalized: d = ray.stw; break;
      case DepthMode::background_at_exit: d = ray.stw + std::exp(-ray.S) * ray.t_exit; break;
    }
    out.depth[r] = float(d);
    out.opacity[r] = float(ray.sw);
    if (opt.height_colour)
      for (int ch = 0; ch < 3; ++ch) out.rgb[3 * r + size_t(ch)] = float(ray.rgb[ch]);
  }
  return out;
}

std::array<double, 3> voxel_point_offset(uint64_t seed, int64_t voxel_index, int point_index) {
  const uint64_t h = splitmix64(seed ^ splitmix64(uint64_t(voxel_index) * 64 + uint64_t(point_index)));
  constexpr double scale = 1.0 / double(1 << 21);
  return {double(h >> 43) * scale, double((h >> 22) & 0x1FFFFF) * scale, double((h >> 1) & 0x1FFFFF) * scale};
}

VoxelResult render_voxels(const LogitField& field, const VoxelOptions& opt, const uint8_t* only) {
  const VoxelGrid& g = opt.grid;
  if (g.nx < 1 || g.ny < 1 || g.nz < 1 || !(g.voxel > 0)) throw std::invalid_argument("render_voxels: empty grid or voxel size <= 0");
  if (opt.points_per_voxel < 1) throw std::invalid_argument("render_voxels: points_per_voxel must be >= 1");
  if (!(opt.threshold > 0 && opt.threshold < 1)) throw std::invalid_argument("render_voxels: threshold must be in (0, 1)");
  if (opt.chunk < 1) throw std::invalid_argument("render_voxels: chunk must be >= 1");
  const double logit_threshold = std::log(opt.threshold / (1.0 - opt.threshold));
  VoxelResult out;
  out.occupied.assign(size_t(g.size()), 0);
  std::vector<int64_t> undecided;
  for (int64_t v = 0; v < g.size(); ++v)
    if (!only || only[v]) undecided.push_back(v);
  out.evaluated_voxels = int64_t(undecided.size());
  std::vector<float> pts, logits;
  std::vector<int64_t> owner;  // voxel of each queried point
  pts.reserve(size_t(3 * opt.chunk));
  logits.reserve(size_t(opt.chunk));
  owner.reserve(size_t(opt.chunk));
  std::vector<int64_t> next;
  next.reserve(undecided.size());
  for (int j = 0; j < opt.points_per_voxel && !undecided.empty(); ++j) {
    // Point j of every undecided voxel, in blocks of `chunk`.
    for (size_t s = 0; s < undecided.size(); s += size_t(opt.chunk)) {
      const size_t e = std::min(undecided.size(), s + size_t(opt.chunk));
      pts.clear();
      owner.clear();
      for (size_t a = s; a < e; ++a) {
        const int64_t v = undecided[a];
        const int64_t i = v / (g.ny * g.nz), jj = (v / g.nz) % g.ny, k = v % g.nz;
        const auto u = voxel_point_offset(opt.seed, v, j);
        const double p[3] = {g.origin[0] + (double(i) + u[0]) * g.voxel, g.origin[1] + (double(jj) + u[1]) * g.voxel,
                             g.origin[2] + (double(k) + u[2]) * g.voxel};
        if (opt.ego_box.contains(p[0], p[1])) continue;  // probability 0 < threshold
        owner.push_back(v);
        pts.insert(pts.end(), {float(p[0]), float(p[1]), float(p[2])});
      }
      logits.resize(owner.size());
      field(pts.data(), int64_t(owner.size()), logits.data());
      out.queries += int64_t(owner.size());
      for (size_t q = 0; q < owner.size(); ++q) {
        if (std::isnan(logits[q])) throw std::runtime_error("render_voxels: the occupancy field returned NaN");
        if (double(logits[q]) >= logit_threshold) out.occupied[size_t(owner[q])] = 1;
      }
    }
    next.clear();
    for (int64_t v : undecided)
      if (!out.occupied[size_t(v)]) next.push_back(v);  // early exit: decided voxels drop out
    undecided.swap(next);
  }
  return out;
}

PinholeCamera PinholeCamera::look_at(const std::array<double, 3>& eye, const std::array<double, 3>& target,
                                     double fov_y_deg, int64_t width, int64_t height) {
  auto norm = [](std::array<double, 3> v) {
    const double l = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    if (!(l > 0)) throw std::invalid_argument("PinholeCamera::look_at: degenerate direction");
    return std::array<double, 3>{v[0] / l, v[1] / l, v[2] / l};
  };
  auto cross = [](const std::array<double, 3>& a, const std::array<double, 3>& b) {
    return std::array<double, 3>{a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
  };
  const auto fwd = norm({target[0] - eye[0], target[1] - eye[1], target[2] - eye[2]});
  const auto right = norm(cross(fwd, {0, 0, 1}));  // OpenCV x: right of the view, up = +z
  const auto down = cross(fwd, right);             // OpenCV y: down
  PinholeCamera c;
  c.width = width;
  c.height = height;
  c.fov_y_deg = fov_y_deg;
  c.position = eye;
  // Columns of R are the camera axes in the ego frame.
  c.rotation = {right[0], down[0], fwd[0], right[1], down[1], fwd[1], right[2], down[2], fwd[2]};
  return c;
}

void PinholeCamera::rays(std::vector<float>& origins, std::vector<float>& dirs) const {
  if (width < 1 || height < 1 || !(fov_y_deg > 0 && fov_y_deg < 180)) throw std::invalid_argument("PinholeCamera: bad size or field of view");
  const double fy = 0.5 / std::tan(fov_y_deg * M_PI / 360.0), fx = fy / (double(width) / double(height));
  origins.resize(size_t(3 * width * height));
  dirs.resize(size_t(3 * width * height));
  for (int64_t v = 0; v < height; ++v)
    for (int64_t u = 0; u < width; ++u) {
      const double x = ((double(u) + 0.5) / double(width) - 0.5) / fx, y = ((double(v) + 0.5) / double(height) - 0.5) / fy;
      double d[3];
      for (int a = 0; a < 3; ++a) d[a] = rotation[size_t(3 * a)] * x + rotation[size_t(3 * a + 1)] * y + rotation[size_t(3 * a + 2)];
      const double l = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
      const size_t p = size_t(3 * (v * width + u));
      for (int a = 0; a < 3; ++a) {
        origins[p + size_t(a)] = float(position[size_t(a)]);
        dirs[p + size_t(a)] = float(d[a] / l);
      }
    }
}

ImageResult render_occupancy_image(const LogitField& field, const PinholeCamera& camera, const Roi& roi, double z_min,
                                   double z_max, int64_t chunk) {
  std::vector<float> o, d;
  camera.rays(o, d);
  RayOptions opt;
  opt.roi = roi;
  opt.roi.min[2] = z_min;
  opt.roi.max[2] = z_max;
  opt.chunk = chunk;
  opt.height_colour = true;
  opt.colour_z_min = z_min;
  opt.colour_z_max = z_max;
  // The release renders without early stop; the 1e-4 stop changes a colour by at most 1e-4.
  RayResult r = render_rays(field, o.data(), d.data(), camera.width * camera.height, opt);
  ImageResult img;
  img.width = camera.width;
  img.height = camera.height;
  img.rgb = std::move(r.rgb);
  img.depth = std::move(r.depth);
  return img;
}

const std::array<std::array<float, 3>, 256>& turbo_lut() {
  // matplotlib's _turbo_data (Google's Turbo, Mikhailov 2019), 256 entries.
  static const std::array<std::array<float, 3>, 256> lut = {{
    {0.18995f, 0.07176f, 0.23217f}, {0.19483f, 0.08339f, 0.26149f}, {0.19956f, 0.09498f, 0.29024f}, {0.20415f, 0.10652f, 0.31844f},
    {0.20860f, 0.11802f, 0.34607f}, {0.21291f, 0.12947f, 0.37314f}, {0.21708f, 0.14087f, 0.39964f}, {0.22111f, 0.15223f, 0.42558f},
    {0.22500f, 0.16354f, 0.45096f}, {0.22875f, 0.17481f, 0.47578f}, {0.23236f, 0.18603f, 0.50004f}, {0.23582f, 0.19720f, 0.52373f},
    {0.23915f, 0.20833f, 0.54686f}, {0.24234f, 0.21941f, 0.56942f}, {0.24539f, 0.23044f, 0.59142f}, {0.24830f, 0.24143f, 0.61286f},
    {0.25107f, 0.25237f, 0.63374f}, {0.25369f, 0.26327f, 0.65406f}, {0.25618f, 0.27412f, 0.67381f}, {0.25853f, 0.28492f, 0.69300f},
    {0.26074f, 0.29568f, 0.71162f}, {0.26280f, 0.30639f, 0.72968f}, {0.26473f, 0.31706f, 0.74718f}, {0.26652f, 0.32768f, 0.76412f},
    {0.26816f, 0.33825f, 0.78050f}, {0.26967f, 0.34878f, 0.79631f}, {0.27103f, 0.35926f, 0.81156f}, {0.27226f, 0.36970f, 0.82624f},
    {0.27334f, 0.38008f, 0.84037f}, {0.27429f, 0.39043f, 0.85393f}, {0.27509f, 0.40072f, 0.86692f}, {0.27576f, 0.41097f, 0.87936f},
    {0.27628f, 0.42118f, 0.89123f}, {0.27667f, 0.43134f, 0.90254f}, {0.27691f, 0.44145f, 0.91328f}, {0.27701f, 0.45152f, 0.92347f},
    {0.27698f, 0.46153f, 0.93309f}, {0.27680f, 0.47151f, 0.94214f}, {0.27648f, 0.48144f, 0.95064f}, {0.27603f, 0.49132f, 0.95857f},
    {0.27543f, 0.50115f, 0.96594f}, {0.27469f, 0.51094f, 0.97275f}, {0.27381f, 0.52069f, 0.97899f}, {0.27273f, 0.53040f, 0.98461f},
    {0.27106f, 0.54015f, 0.98930f}, {0.26878f, 0.54995f, 0.99303f}, {0.26592f, 0.55979f, 0.99583f}, {0.26252f, 0.56967f, 0.99773f},
    {0.25862f, 0.57958f, 0.99876f}, {0.25425f, 0.58950f, 0.99896f}, {0.24946f, 0.59943f, 0.99835f}, {0.24427f, 0.60937f, 0.99697f},
    {0.23874f, 0.61931f, 0.99485f}, {0.23288f, 0.62923f, 0.99202f}, {0.22676f, 0.63913f, 0.98851f}, {0.22039f, 0.64901f, 0.98436f},
    {0.21382f, 0.65886f, 0.97959f}, {0.20708f, 0.66866f, 0.97423f}, {0.20021f, 0.67842f, 0.96833f}, {0.19326f, 0.68812f, 0.96190f},
    {0.18625f, 0.69775f, 0.95498f}, {0.17923f, 0.70732f, 0.94761f}, {0.17223f, 0.71680f, 0.93981f}, {0.16529f, 0.72620f, 0.93161f},
    {0.15844f, 0.73551f, 0.92305f}, {0.15173f, 0.74472f, 0.91416f}, {0.14519f, 0.75381f, 0.90496f}, {0.13886f, 0.76279f, 0.89550f},
    {0.13278f, 0.77165f, 0.88580f}, {0.12698f, 0.78037f, 0.87590f}, {0.12151f, 0.78896f, 0.86581f}, {0.11639f, 0.79740f, 0.85559f},
    {0.11167f, 0.80569f, 0.84525f}, {0.10738f, 0.81381f, 0.83484f}, {0.10357f, 0.82177f, 0.82437f}, {0.10026f, 0.82955f, 0.81389f},
    {0.09750f, 0.83714f, 0.80342f}, {0.09532f, 0.84455f, 0.79299f}, {0.09377f, 0.85175f, 0.78264f}, {0.09287f, 0.85875f, 0.77240f},
    {0.09267f, 0.86554f, 0.76230f}, {0.09320f, 0.87211f, 0.75237f}, {0.09451f, 0.87844f, 0.74265f}, {0.09662f, 0.88454f, 0.73316f},
    {0.09958f, 0.89040f, 0.72393f}, {0.10342f, 0.89600f, 0.71500f}, {0.10815f, 0.90142f, 0.70599f}, {0.11374f, 0.90673f, 0.69651f},
    {0.12014f, 0.91193f, 0.68660f}, {0.12733f, 0.91701f, 0.67627f}, {0.13526f, 0.92197f, 0.66556f}, {0.14391f, 0.92680f, 0.65448f},
    {0.15323f, 0.93151f, 0.64308f}, {0.16319f, 0.93609f, 0.63137f}, {0.17377f, 0.94053f, 0.61938f}, {0.18491f, 0.94484f, 0.60713f},
    {0.19659f, 0.94901f, 0.59466f}, {0.20877f, 0.95304f, 0.58199f}, {0.22142f, 0.95692f, 0.56914f}, {0.23449f, 0.96065f, 0.55614f},
    {0.24797f, 0.96423f, 0.54303f}, {0.26180f, 0.96765f, 0.52981f}, {0.27597f, 0.97092f, 0.51653f}, {0.29042f, 0.97403f, 0.50321f},
    {0.30513f, 0.97697f, 0.48987f}, {0.32006f, 0.97974f, 0.47654f}, {0.33517f, 0.98234f, 0.46325f}, {0.35043f, 0.98477f, 0.45002f},
    {0.36581f, 0.98702f, 0.43688f}, {0.38127f, 0.98909f, 0.42386f}, {0.39678f, 0.99098f, 0.41098f}, {0.41229f, 0.99268f, 0.39826f},
    {0.42778f, 0.99419f, 0.38575f}, {0.44321f, 0.99551f, 0.37345f}, {0.45854f, 0.99663f, 0.36140f}, {0.47375f, 0.99755f, 0.34963f},
    {0.48879f, 0.99828f, 0.33816f}, {0.50362f, 0.99879f, 0.32701f}, {0.51822f, 0.99910f, 0.31622f}, {0.53255f, 0.99919f, 0.30581f},
    {0.54658f, 0.99907f, 0.29581f}, {0.56026f, 0.99873f, 0.28623f}, {0.57357f, 0.99817f, 0.27712f}, {0.58646f, 0.99739f, 0.26849f},
    {0.59891f, 0.99638f, 0.26038f}, {0.61088f, 0.99514f, 0.25280f}, {0.62233f, 0.99366f, 0.24579f}, {0.63323f, 0.99195f, 0.23937f},
    {0.64362f, 0.98999f, 0.23356f}, {0.65394f, 0.98775f, 0.22835f}, {0.66428f, 0.98524f, 0.22370f}, {0.67462f, 0.98246f, 0.21960f},
    {0.68494f, 0.97941f, 0.21602f}, {0.69525f, 0.97610f, 0.21294f}, {0.70553f, 0.97255f, 0.21032f}, {0.71577f, 0.96875f, 0.20815f},
    {0.72596f, 0.96470f, 0.20640f}, {0.73610f, 0.96043f, 0.20504f}, {0.74617f, 0.95593f, 0.20406f}, {0.75617f, 0.95121f, 0.20343f},
    {0.76608f, 0.94627f, 0.20311f}, {0.77591f, 0.94113f, 0.20310f}, {0.78563f, 0.93579f, 0.20336f}, {0.79524f, 0.93025f, 0.20386f},
    {0.80473f, 0.92452f, 0.20459f}, {0.81410f, 0.91861f, 0.20552f}, {0.82333f, 0.91253f, 0.20663f}, {0.83241f, 0.90627f, 0.20788f},
    {0.84133f, 0.89986f, 0.20926f}, {0.85010f, 0.89328f, 0.21074f}, {0.85868f, 0.88655f, 0.21230f}, {0.86709f, 0.87968f, 0.21391f},
    {0.87530f, 0.87267f, 0.21555f}, {0.88331f, 0.86553f, 0.21719f}, {0.89112f, 0.85826f, 0.21880f}, {0.89870f, 0.85087f, 0.22038f},
    {0.90605f, 0.84337f, 0.22188f}, {0.91317f, 0.83576f, 0.22328f}, {0.92004f, 0.82806f, 0.22456f}, {0.92666f, 0.82025f, 0.22570f},
    {0.93301f, 0.81236f, 0.22667f}, {0.93909f, 0.80439f, 0.22744f}, {0.94489f, 0.79634f, 0.22800f}, {0.95039f, 0.78823f, 0.22831f},
    {0.95560f, 0.78005f, 0.22836f}, {0.96049f, 0.77181f, 0.22811f}, {0.96507f, 0.76352f, 0.22754f}, {0.96931f, 0.75519f, 0.22663f},
    {0.97323f, 0.74682f, 0.22536f}, {0.97679f, 0.73842f, 0.22369f}, {0.98000f, 0.73000f, 0.22161f}, {0.98289f, 0.72140f, 0.21918f},
    {0.98549f, 0.71250f, 0.21650f}, {0.98781f, 0.70330f, 0.21358f}, {0.98986f, 0.69382f, 0.21043f}, {0.99163f, 0.68408f, 0.20706f},
    {0.99314f, 0.67408f, 0.20348f}, {0.99438f, 0.66386f, 0.19971f}, {0.99535f, 0.65341f, 0.19577f}, {0.99607f, 0.64277f, 0.19165f},
    {0.99654f, 0.63193f, 0.18738f}, {0.99675f, 0.62093f, 0.18297f}, {0.99672f, 0.60977f, 0.17842f}, {0.99644f, 0.59846f, 0.17376f},
    {0.99593f, 0.58703f, 0.16899f}, {0.99517f, 0.57549f, 0.16412f}, {0.99419f, 0.56386f, 0.15918f}, {0.99297f, 0.55214f, 0.15417f},
    {0.99153f, 0.54036f, 0.14910f}, {0.98987f, 0.52854f, 0.14398f}, {0.98799f, 0.51667f, 0.13883f}, {0.98590f, 0.50479f, 0.13367f},
    {0.98360f, 0.49291f, 0.12849f}, {0.98108f, 0.48104f, 0.12332f}, {0.97837f, 0.46920f, 0.11817f}, {0.97545f, 0.45740f, 0.11305f},
    {0.97234f, 0.44565f, 0.10797f}, {0.96904f, 0.43399f, 0.10294f}, {0.96555f, 0.42241f, 0.09798f}, {0.96187f, 0.41093f, 0.09310f},
    {0.95801f, 0.39958f, 0.08831f}, {0.95398f, 0.38836f, 0.08362f}, {0.94977f, 0.37729f, 0.07905f}, {0.94538f, 0.36638f, 0.07461f},
    {0.94084f, 0.35566f, 0.07031f}, {0.93612f, 0.34513f, 0.06616f}, {0.93125f, 0.33482f, 0.06218f}, {0.92623f, 0.32473f, 0.05837f},
    {0.92105f, 0.31489f, 0.05475f}, {0.91572f, 0.30530f, 0.05134f}, {0.91024f, 0.29599f, 0.04814f}, {0.90463f, 0.28696f, 0.04516f},
    {0.89888f, 0.27824f, 0.04243f}, {0.89298f, 0.26981f, 0.03993f}, {0.88691f, 0.26152f, 0.03753f}, {0.88066f, 0.25334f, 0.03521f},
    {0.87422f, 0.24526f, 0.03297f}, {0.86760f, 0.23730f, 0.03082f}, {0.86079f, 0.22945f, 0.02875f}, {0.85380f, 0.22170f, 0.02677f},
    {0.84662f, 0.21407f, 0.02487f}, {0.83926f, 0.20654f, 0.02305f}, {0.83172f, 0.19912f, 0.02131f}, {0.82399f, 0.19182f, 0.01966f},
    {0.81608f, 0.18462f, 0.01809f}, {0.80799f, 0.17753f, 0.01660f}, {0.79971f, 0.17055f, 0.01520f}, {0.79125f, 0.16368f, 0.01387f},
    {0.78260f, 0.15693f, 0.01264f}, {0.77377f, 0.15028f, 0.01148f}, {0.76476f, 0.14374f, 0.01041f}, {0.75556f, 0.13731f, 0.00942f},
    {0.74617f, 0.13098f, 0.00851f}, {0.73661f, 0.12477f, 0.00769f}, {0.72686f, 0.11867f, 0.00695f}, {0.71692f, 0.11268f, 0.00629f},
    {0.70680f, 0.10680f, 0.00571f}, {0.69650f, 0.10102f, 0.00522f}, {0.68602f, 0.09536f, 0.00481f}, {0.67535f, 0.08980f, 0.00449f},
    {0.66449f, 0.08436f, 0.00424f}, {0.65345f, 0.07902f, 0.00408f}, {0.64223f, 0.07380f, 0.00401f}, {0.63082f, 0.06868f, 0.00401f},
    {0.61923f, 0.06367f, 0.00410f}, {0.60746f, 0.05878f, 0.00427f}, {0.59550f, 0.05399f, 0.00453f}, {0.58336f, 0.04931f, 0.00486f},
    {0.57103f, 0.04474f, 0.00529f}, {0.55852f, 0.04028f, 0.00579f}, {0.54583f, 0.03593f, 0.00638f}, {0.53295f, 0.03169f, 0.00705f},
    {0.51989f, 0.02756f, 0.00780f}, {0.50664f, 0.02354f, 0.00863f}, {0.49321f, 0.01963f, 0.00955f}, {0.47960f, 0.01583f, 0.01055f},
  }};
  return lut;
}

std::array<float, 3> turbo(double x) {
  if (!(x >= 0)) x = 0;  // NaN -> 0 as well
  if (x > 1) x = 1;
  return turbo_lut()[size_t(std::floor(x * 255.0))];
}

}  // namespace vigt::eval

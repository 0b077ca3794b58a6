// Ray caster (analytic answers), LiDAR simulation, and the acceptance check that LiDAR points
// loaded from disk and projected with the stored calibration land on the rendered surfaces.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <set>

#include "data/frame.h"
#include "data/synth/render.h"
#include "data/synth/sample.h"
#include "data/synth/writer.h"
#include "synth_test_util.h"

using namespace vigt;
using namespace vigt::synth;

TEST_CASE("synth/raycast/primitives_analytic") {
  Primitive box;
  box.shape = ShapeKind::box;
  box.center = {10, 0, 1};
  box.half = {1, 2, 1};
  const double yaw = 0.3;
  box.cos_yaw = std::cos(yaw), box.sin_yaw = std::sin(yaw);
  Vec3 n, l;
  // Along the box's own x axis from 5 m away: enters at 4 m, normal -x_local.
  const Vec3 ax{std::cos(yaw), std::sin(yaw), 0};
  const Vec3 o = box.center - ax * 5.0;
  CHECK(intersect_primitive(box, o, ax, 1e-6, 100, &n, &l) == doctest::Approx(4.0).epsilon(1e-12));
  CHECK(n.x == doctest::Approx(-ax.x));
  CHECK(n.y == doctest::Approx(-ax.y));
  CHECK(std::isinf(intersect_primitive(box, o, ax, 1e-6, 3.9, nullptr, nullptr)));  // beyond t_max
  CHECK(std::isinf(intersect_primitive(box, o, Vec3{0, 0, 1}, 1e-6, 100, nullptr, nullptr)));

  Primitive cyl;
  cyl.shape = ShapeKind::cylinder_z;
  cyl.center = {0, 5, 2};
  cyl.half = {0.5, 0.5, 2};
  CHECK(intersect_primitive(cyl, {0, 0, 1}, {0, 1, 0}, 1e-6, 100, &n, nullptr) == doctest::Approx(4.5));
  CHECK(n.y == doctest::Approx(-1.0));
  CHECK(std::isinf(intersect_primitive(cyl, {0, 0, 4.5}, {0, 1, 0}, 1e-6, 100, nullptr, nullptr)));  // above it
  // Down onto the cap.
  CHECK(intersect_primitive(cyl, {0.2, 5, 10}, {0, 0, -1}, 1e-6, 100, &n, nullptr) == doctest::Approx(6.0));
  CHECK(n.z == doctest::Approx(1.0));

  Primitive wheel;
  wheel.shape = ShapeKind::cylinder_y;
  wheel.center = {3, 0, 0.3};
  wheel.half = {0.3, 0.1, 0.3};
  CHECK(intersect_primitive(wheel, {0, 0, 0.3}, {1, 0, 0}, 1e-6, 100, nullptr, nullptr) == doctest::Approx(2.7));
  CHECK(intersect_primitive(wheel, {3, -5, 0.3}, {0, 1, 0}, 1e-6, 100, nullptr, nullptr) == doctest::Approx(4.9));

  Primitive ell;
  ell.shape = ShapeKind::ellipsoid;
  ell.center = {0, 0, 5};
  ell.half = {2, 1, 3};
  CHECK(intersect_primitive(ell, {0, 0, 0}, {0, 0, 1}, 1e-6, 100, &n, nullptr) == doctest::Approx(2.0));
  CHECK(n.z == doctest::Approx(-1.0));
  CHECK(intersect_primitive(ell, {-10, 0, 5}, {1, 0, 0}, 1e-6, 100, nullptr, nullptr) == doctest::Approx(8.0));
  CHECK(ell.contains({1.9, 0, 5}));
  CHECK(!ell.contains({2.1, 0, 5}));
}

TEST_CASE("synth/geometry/closest_point") {
  // Analytic cases per shape, then the defining property on a lattice: the returned point is in
  // the (closed) solid and no lattice point inside the solid is nearer.
  Primitive box, cyl, wheel, ell;
  box.shape = ShapeKind::box, box.center = {10, 0, 1}, box.half = {1, 2, 1};
  box.cos_yaw = std::cos(0.3), box.sin_yaw = std::sin(0.3);
  cyl.shape = ShapeKind::cylinder_z, cyl.center = {0, 5, 2}, cyl.half = {0.5, 0.5, 2};
  wheel.shape = ShapeKind::cylinder_y, wheel.center = {3, 0, 0.3}, wheel.half = {0.3, 0.1, 0.3};
  ell.shape = ShapeKind::ellipsoid, ell.center = {0, 0, 5}, ell.half = {2, 1, 3};
  ell.cos_yaw = std::cos(1.1), ell.sin_yaw = std::sin(1.1);
  CHECK(norm(cyl.closest_point({0, 7, 2}) - Vec3{0, 5.5, 2}) < 1e-12);
  CHECK(norm(cyl.closest_point({0, 7, 10}) - Vec3{0, 5.5, 4}) < 1e-12);  // the cap's rim
  CHECK(norm(box.closest_point({10, 0, 1.5}) - Vec3{10, 0, 1.5}) == 0.0);  // inside: itself
  const Vec3 e_axis = ell.center + ell.dir_to_world({5, 0, 0});
  CHECK(norm(ell.closest_point(e_axis) - (ell.center + ell.dir_to_world({2, 0, 0}))) < 1e-9);
  for (const Primitive* p : {&box, &cyl, &wheel, &ell}) {
    Vec3 lo, hi;
    p->world_bounds(lo, hi);
    int outside = 0;
    for (int k = 0; k < 40; ++k) {
      const Vec3 q{lo.x - 1 + (hi.x - lo.x + 2) * ((k * 7) % 40) / 39.0, lo.y - 1 + (hi.y - lo.y + 2) * ((k * 13) % 40) / 39.0,
                   lo.z - 1 + (hi.z - lo.z + 2) * ((k * 29) % 40) / 39.0};
      const Vec3 c = p->closest_point(q);
      // In the solid, up to rounding: nudged 1e-9 towards the centre it is contained.
      CHECK(p->contains(c + (p->center - c) * 1e-9));
      if (p->contains(q)) {
        CHECK(norm(c - q) == 0.0);
        continue;
      }
      ++outside;
      double best = 1e9;
      for (int a = 0; a <= 20; ++a)
        for (int b = 0; b <= 20; ++b)
          for (int e = 0; e <= 20; ++e) {
            const Vec3 r{lo.x + (hi.x - lo.x) * a / 20.0, lo.y + (hi.y - lo.y) * b / 20.0, lo.z + (hi.z - lo.z) * e / 20.0};
            if (p->contains(r)) best = std::min(best, norm(r - q));
          }
      CHECK(norm(c - q) <= best + 1e-9);
    }
    CHECK(outside > 10);
  }
}

TEST_CASE("synth/raycast/ground_hits_lie_on_the_height_field") {
  // Rays from sensor height downwards in all directions: the hit must satisfy z = h(x, y)
  // (refined to |z - h| <= 1e-7 m or a 1e-5 m bracket along the ray) except on a kerb face, where z lies
  // between the two levels; off the kerbs its normal is the height field's (the smooth part's gradient
  // is analytic, so checked here against central differences of h). And the grid traversal must agree
  // with a brute-force test of every primitive.
  const Scene sc = generate_scene(4242);
  const RayCaster rc(sc);
  int ground = 0, kerb = 0, checked = 0, smooth_normals = 0;
  for (int k = 0; k < 2000; ++k) {
    const double az = 2 * kPi * k / 2000.0, el = -deg2rad(1 + 29 * ((k * 37) % 100) / 100.0);
    const Vec3 o{0.9, 0, 1.8}, d{std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el)};
    const Hit h = rc.intersect(o, d, 120);
    // Brute force over all primitives.
    double best = 120;
    for (const Primitive& p : sc.primitives) best = std::min(best, intersect_primitive(p, o, d, 1e-4, best, nullptr, nullptr));
    const Hit g = rc.intersect_ground(o, d, best);
    const double brute = g.kind == HitKind::ground ? g.t : best;
    if (h.kind != HitKind::none || brute < 120) {
      ++checked;
      CHECK(h.t == doctest::Approx(brute).epsilon(1e-9));
    }
    if (h.kind != HitKind::ground) continue;
    const Vec3 p = o + d * h.t;
    const double dz = p.z - sc.ground.height(p.x, p.y);
    if (std::abs(dz) < 2e-5) {
      ++ground;
      const Ground& gr = sc.ground;
      const bool near_kerb = std::abs(gr.relief(p.x + 0.03, p.y) - gr.relief(p.x - 0.03, p.y)) > 0.01 ||
                             std::abs(gr.relief(p.x, p.y + 0.03) - gr.relief(p.x, p.y - 0.03)) > 0.01;
      if (!near_kerb) {
        const double e = 1e-4;
        const double gx = (gr.height(p.x + e, p.y) - gr.height(p.x - e, p.y)) / (2 * e);
        const double gy = (gr.height(p.x, p.y + e) - gr.height(p.x, p.y - e)) / (2 * e);
        const Vec3 n = normalized(Vec3{-gx, -gy, 1});
        CHECK(dot(h.normal, n) > 1 - 1e-6);
        ++smooth_normals;
      }
    } else if (std::abs(dz) <= sc.ground.curb + sc.ground.crown + 1e-3) ++kerb;
    else FAIL_CHECK("ground hit " << dz << " m off the surface");
  }
  CHECK(checked > 1500);
  CHECK(ground > 1000);
  CHECK(smooth_normals > 900);
  CHECK(kerb < ground / 10);
}

TEST_CASE("synth/lidar/sweep_properties") {
  const SynthSample s = generate_sample(9, 0);  // nuscenes6: one 32-beam LIDAR_TOP
  REQUIRE(s.sweeps.size() == 1);
  const LidarSweep& sw = s.sweeps[0];
  CHECK(sw.rays == 32 * 1024);
  const int64_t n = sw.size();
  CHECK(n > sw.rays / 3);
  CHECK(n < sw.rays);
  int64_t ego = 0;
  std::set<int> rings;
  double i_min = 1e9, i_max = -1e9, r_max = 0, r_min = 1e9;
  for (int64_t i = 0; i < n; ++i) {
    const float* p = &sw.points[size_t(5 * i)];
    ego += sw.ego_hit[size_t(i)];
    rings.insert(int(p[4]));
    CHECK(p[3] == std::round(p[3]));
    i_min = std::min<double>(i_min, p[3]), i_max = std::max<double>(i_max, p[3]);
    const double r = std::sqrt(double(p[0]) * p[0] + double(p[1]) * p[1] + double(p[2]) * p[2]);
    r_max = std::max(r_max, r), r_min = std::min(r_min, r);
  }
  // Ego-body returns exist (the lower beams meet the roof and bonnet) and all lie within 3.5 m.
  CHECK(ego > n / 20);
  CHECK(ego < n / 2);
  // Every ring that clears the body returns points; the lowest rings meet the roof closer than
  // the 1 m minimum range and return nothing (as a real roof-mounted HDL-32E's lowest beams).
  CHECK(rings.size() >= 20);
  CHECK(*rings.rbegin() == 31);
  CHECK(i_min >= 0);
  CHECK(i_max <= 255);
  CHECK(i_max > 100);        // lane paint / signs reflect strongly
  CHECK(r_max <= 70.1);      // max range + noise
  CHECK(r_min >= 0.9);       // min range 1 m - noise
  // The nuScenes sensor frame: +y forward. Ground returns straight ahead have y > 0.
  const Rig& rig = s.rig;
  CHECK(rig.lidars[0].lidar_to_ego.R.col(1).x == doctest::Approx(1.0).epsilon(0.01));
}

namespace {

struct Agreement {
  int64_t projected = 0, bracket = 0, strict = 0;
  int64_t hidden = 0;    // farther than every neighbouring rendered depth: hidden from the camera
  int64_t in_front = 0;  // nearer than every neighbouring rendered depth: should not happen
};

// Projects the loaded frame's points into each camera with the stored calibration and compares
// their camera depth with the depth image rendered by the same ray caster.
//   bracket: the depth lies within the range of the 2x2 pixel centres around (u, v), +-tol.
//     Why this is the right test: for a plane, 1/z is affine in (u, v), so z anywhere inside the
//     square of four pixel centres lies between the corner values; the square also spans an
//     occlusion edge, so points on either side pass. tol = 5 cm + 0.5 % of z covers the 2 cm
//     range noise (2.5 sigma) and the curvature of cylinders, ellipsoids and ground waves.
//   strict: |z - depth(pixel containing (u, v))| < 10 cm + 5 % of z.
Agreement agreement(const data::Frame& f, const SynthSample& s, double yaw_error_deg = 0) {
  Agreement a;
  for (size_t c = 0; c < f.cameras.size(); ++c) {
    const data::CameraView& cv = f.cameras[c];
    const CameraModel& cam = s.rig.cameras[c];
    REQUIRE(cv.channel == cam.name);
    const Tensor depth = render_depth(*s.caster, cam);
    const float* D = depth.data<float>();
    const int W = int(cv.width), H = int(cv.height);
    const double* K = cv.intrinsics.data<double>();
    const double* T = cv.ego_to_cam.data<double>();
    const double ce = std::cos(deg2rad(yaw_error_deg)), se = std::sin(deg2rad(yaw_error_deg));
    const float* P = f.points.data<float>();
    for (int64_t i = 0; i < f.points.size(0); ++i) {
      const double x = P[3 * i], y = P[3 * i + 1], z = P[3 * i + 2];
      double xc = T[0] * x + T[1] * y + T[2] * z + T[3];
      const double yc = T[4] * x + T[5] * y + T[6] * z + T[7];
      double zc = T[8] * x + T[9] * y + T[10] * z + T[11];
      if (yaw_error_deg != 0) {  // negative control: a calibration wrong by a small rotation
        const double xr = ce * xc + se * zc, zr = -se * xc + ce * zc;
        xc = xr, zc = zr;
      }
      if (zc < 0.5) continue;
      const double u = K[0] * xc / zc + K[2], v = K[4] * yc / zc + K[5];
      if (u < 0.5 || v < 0.5 || u >= W - 0.5 || v >= H - 0.5) continue;  // keep all 4 neighbours inside
      ++a.projected;
      const int i0 = int(std::floor(u - 0.5)), j0 = int(std::floor(v - 0.5));
      double lo = 1e30, hi = 0;
      for (int dj = 0; dj < 2; ++dj)
        for (int di = 0; di < 2; ++di) {
          const double d = D[(j0 + dj) * W + i0 + di];
          const double dd = d == 0 ? 1e30 : d;  // sky: infinitely far
          lo = std::min(lo, dd), hi = std::max(hi, dd);
        }
      const double tol = 0.05 + 0.005 * zc;
      if (zc >= lo - tol && zc <= hi + tol) ++a.bracket;
      else if (zc > hi + tol) ++a.hidden;
      else ++a.in_front;
      const double d0 = D[int(std::floor(v)) * W + int(std::floor(u))];
      if (d0 > 0 && std::abs(zc - d0) < 0.1 + 0.05 * zc) ++a.strict;
    }
  }
  return a;
}

}  // namespace

TEST_CASE("synth/lidar/projected_points_land_on_rendered_surfaces") {
  // Scenes 0, 1, 2, 3 of one seed are the four families (nuscenes6, av2_7, wild, waymo5). Each is
  // written to disk and read back with load_frame, so the check covers the stored calibration
  // (K, T_cam_to_ego, T_lidar_to_ego of one or two LiDARs) and the .pcd.bin points.
  for (int64_t index = 0; index < 4; ++index) {
    const SynthSample s = generate_sample(31, index);
    vigt::test::TempDir dir("depth");
    write_sample(s, dir.path());
    data::LoadOptions lo;
    lo.load_images = false;
    const data::Frame f = data::load_frame(dir.path(), lo);
    const Agreement a = agreement(f, s);
    const double bracket = double(a.bracket) / a.projected, strict = double(a.strict) / a.projected;
    MESSAGE(std::string(family_name(s.family)) << ": " << a.projected << " points project into a camera; " << bracket * 100
                                  << " % bracket-agree, " << strict * 100 << " % strict-agree; "
                                  << a.hidden << " hidden behind a nearer surface, " << a.in_front << " in front");
    CHECK(a.projected > 2000);
    // What may disagree: points the camera cannot see because a nearer surface hides them from its
    // viewpoint (the LiDAR sits 0.3-0.9 m from the cameras, up to 1.2 m in the wild rig with its
    // +-0.3 m mount height: parallax), and thin structures (poles, wheels) that fall between
    // pixel centres. Measured 96.8-99.6 % over the four families; 95 % leaves margin, while a
    // calibration error of 1 deg drops it to ~75 % (checked next). Points nearer than every
    // neighbouring rendered depth would mean a wrong projection: only thin-object aliasing
    // can cause them, so they must stay rare.
    CHECK(bracket >= 0.95);
    CHECK(strict >= 0.90);
    CHECK(double(a.in_front) / a.projected < 0.01);
    if (index < 2) {
      const Agreement wrong = agreement(f, s, 1.0);
      const double wrong_bracket = double(wrong.bracket) / wrong.projected;
      MESSAGE("  with a 1 deg yaw error: " << wrong_bracket * 100 << " % bracket-agree");
      CHECK(wrong_bracket < bracket - 0.1);
    }
  }
}

TEST_CASE("synth/render/depth_images_encode_the_rendered_depth") {
  // The `images=depth` diagnostic control: what the trainer reads (frame.cameras[c].image) must be
  // the camera's own rendered depth, decodable from the green channel (exp(-z / 20 m)) to within
  // its 8-bit step, with black sky.
  SynthConfig config;
  config.image_content = SynthConfig::ImageContent::depth;
  const SynthSample s = generate_sample(31, 1, config);
  REQUIRE(s.frame.cameras.size() == s.rig.cameras.size());
  int64_t sky = 0;  // over all cameras: a view into a street canyon can be all facade
  for (size_t c = 0; c < s.rig.cameras.size(); ++c) {
    const Tensor depth = render_depth(*s.caster, s.rig.cameras[c]);
    const Tensor& image = s.frame.cameras[c].image;
    REQUIRE(image.dtype() == DType::u8);
    const int64_t n = depth.numel();
    REQUIRE(image.numel() == 3 * n);
    const float* z = depth.data<float>();
    REQUIRE(image.is_contiguous());
    const uint8_t* px = image.data<uint8_t>();
    int64_t surface = 0, decoded = 0;
    for (int64_t i = 0; i < n; ++i) {
      if (z[i] <= 0) {
        ++sky;
        CHECK((px[i] | px[n + i] | px[2 * n + i]) == 0);
        continue;
      }
      ++surface;
      CHECK(px[i] == std::lround(255 * std::min(1.0, 2.0 / z[i])));
      // Green's step is 20 m / (255 g) in z: within one level the decoded depth is within
      // 20 / (255 g) m, so compare where g >= 8 (z < ~70 m).
      const double g = px[n + i];
      if (g >= 8) {
        const double z_decoded = -20.0 * std::log(g / 255.0), step = 20.0 / g;
        if (std::abs(z_decoded - z[i]) <= step) ++decoded;
      } else {
        ++decoded;
      }
    }
    CHECK(surface > n / 4);
    CHECK(decoded == surface);
  }
  CHECK(sky > 0);
}

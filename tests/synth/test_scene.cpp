// Scene grammar and rigs: determinism, content, ground relief, families, jitter bounds, bad input.
#include <doctest/doctest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <map>
#include <set>

#include "data/synth/rig.h"
#include "data/synth/sample.h"
#include "data/synth/scene.h"

using namespace vigt;
using namespace vigt::synth;

namespace {

bool same_primitive(const Primitive& a, const Primitive& b) {
  return a.shape == b.shape && a.material == b.material && a.semantic == b.semantic && a.center.x == b.center.x &&
         a.center.y == b.center.y && a.center.z == b.center.z && a.half.x == b.half.x && a.half.y == b.half.y &&
         a.half.z == b.half.z && a.cos_yaw == b.cos_yaw && a.color.x == b.color.x && a.texture_seed == b.texture_seed;
}

}  // namespace

TEST_CASE("synth/scene/deterministic_from_seed") {
  const Scene a = generate_scene(12345), b = generate_scene(12345), c = generate_scene(12346);
  REQUIRE(a.primitives.size() == b.primitives.size());
  for (size_t i = 0; i < a.primitives.size(); ++i) CHECK(same_primitive(a.primitives[i], b.primitives[i]));
  CHECK(a.ground.height(13.7, -4.2) == b.ground.height(13.7, -4.2));
  CHECK(a.sun.direction.x == b.sun.direction.x);
  // Another seed is another layout.
  bool differs = a.primitives.size() != c.primitives.size();
  for (size_t i = 0; !differs && i < a.primitives.size(); ++i) differs = !same_primitive(a.primitives[i], c.primitives[i]);
  CHECK(differs);
}

TEST_CASE("synth/scene/content_and_layout") {
  // Over 16 seeds: every scene has buildings, cars (10-40 asked; placement may reject some),
  // poles, trees and pedestrians; the ego box + 2 m margin stays empty; sizes stay in the
  // grammar's ranges; some scenes have a cross street, some trucks.
  int crosses = 0, trucks = 0;
  for (uint64_t seed = 0; seed < 16; ++seed) {
    const Scene s = generate_scene(mix64(seed, 99));
    CHECK(s.num_buildings >= 4);
    CHECK(s.num_cars + s.num_trucks >= 5);
    CHECK(s.num_cars + s.num_trucks <= 40);
    CHECK(s.num_poles >= 1);
    CHECK(s.num_trees >= 1);
    CHECK(s.num_pedestrians >= 1);
    crosses += s.ground.roads.size() > 1;
    trucks += s.num_trucks > 0;
    // Nothing reaches into the ego box grown by 1.5 m (the placement map keeps 2 m free at
    // 0.5 m resolution): sample that region every 0.25 m.
    for (double x = -2.5; x <= 5.0; x += 0.25)
      for (double y = -2.5; y <= 2.5; y += 0.25)
        for (double z = 0.3; z <= 2.5; z += 0.5)
          for (const Primitive& p : s.primitives)
            if (p.contains(s.ego_to_world.apply({x, y, z})))
              FAIL_CHECK("a primitive (material " << int(p.material) << ") reaches the ego margin at (" << x << ", " << y << ", " << z << ")");
    for (const Primitive& p : s.primitives) {
      if (p.material == Material::building) {
        CHECK(p.half.x * 2 >= 6 - 1e-9);
        CHECK(p.half.x * 2 <= 25 + 1e-9);
      }
      if (p.material == Material::pedestrian) CHECK((p.half.z * 2 >= 1.5 && p.half.z * 2 <= 1.9));
    }
  }
  CHECK(crosses >= 2);
  CHECK(crosses <= 14);
  CHECK(trucks >= 1);
}

TEST_CASE("synth/scene/uneven_ground_and_curbs") {
  const Scene s = generate_scene(777);
  const Ground& g = s.ground;
  // Relief over the ROI: the waves (0.1-0.6 m peak to peak) and slope make the ground non-flat.
  double lo = 1e9, hi = -1e9;
  for (double x = -40; x <= 40; x += 2)
    for (double y = -40; y <= 40; y += 2) {
      lo = std::min(lo, g.base(x, y)), hi = std::max(hi, g.base(x, y));
    }
  CHECK(hi - lo > 0.05);
  CHECK(std::abs(g.height(0, 0)) < 1e-9);  // the ego stands at z = 0
  // A kerb: stepping from the road edge onto the sidewalk raises the surface by `curb`.
  const Road& r = g.roads[0];
  const double edge = 0.5 * r.width;
  auto at = [&](double s, double lat) { return std::array<double, 2>{r.ox + r.ux * s - r.uy * lat, r.oy + r.uy * s + r.ux * lat}; };
  const auto in = at(30, edge - 0.01), out = at(30, edge + 0.01);
  CHECK(g.region(in[0], in[1]) != GroundRegion::sidewalk);
  if (g.road_at(out[0], out[1]) < 0) {
    CHECK(g.region(out[0], out[1]) == GroundRegion::sidewalk);
    CHECK(g.height(out[0], out[1]) - g.height(in[0], in[1]) == doctest::Approx(g.curb).epsilon(0.05));
  }
  CHECK(g.curb >= 0.12);
  CHECK(g.curb <= 0.2);
  // The height bounds used by the ray caster hold.
  for (double x = -80; x <= 80; x += 3.7)
    for (double y = -80; y <= 80; y += 3.1) {
      CHECK(g.height(x, y) <= g.h_max);
      CHECK(g.height(x, y) >= g.h_min);
    }
}

TEST_CASE("synth/rig/families") {
  CHECK(std::string(family_name(kHeldOutFamily)) == "waymo5");
  const std::map<RigFamily, std::set<size_t>> cameras = {
      {RigFamily::nuscenes6, {6}}, {RigFamily::av2_7, {7}}, {RigFamily::waymo5, {5}}, {RigFamily::wild, {6, 7}}};
  for (const auto& [family, counts] : cameras)
    for (uint64_t seed = 0; seed < 6; ++seed) {
      const Rig rig = make_rig(family, mix64(seed, 5), 56);
      const std::string name = family_name(family);  // not the binding itself: clang 14 cannot capture it in CAPTURE's lambda
      CAPTURE(name);
      CHECK(counts.count(rig.cameras.size()) == 1);
      int fronts = 0;
      for (const CameraModel& c : rig.cameras) {
        fronts += c.is_front;
        CHECK(std::min(c.width, c.height) == 56);
        // Rotation orthonormal with det +1 (load_frame rejects anything else).
        const Mat3 rtr = c.cam_to_ego.R.transposed() * c.cam_to_ego.R;
        for (int i = 0; i < 3; ++i)
          for (int j = 0; j < 3; ++j) CHECK(rtr.m[i][j] == doctest::Approx(i == j ? 1.0 : 0.0).epsilon(1e-12));
        CHECK(dot(cross(c.cam_to_ego.R.col(0), c.cam_to_ego.R.col(1)), c.cam_to_ego.R.col(2)) == doctest::Approx(1.0));
        // Optical axis about level: pitch jitter <= 1 deg on top of a nominal <= 3 deg.
        CHECK(std::abs(c.cam_to_ego.R.col(2).z) < std::sin(deg2rad(4.01)));
      }
      CHECK(fronts == 1);
      const CameraModel& front = *std::find_if(rig.cameras.begin(), rig.cameras.end(), [](const CameraModel& c) { return c.is_front; });
      const Vec3 axis = front.cam_to_ego.R.col(2);
      const double yaw = std::atan2(axis.y, axis.x) * 180 / kPi;
      CHECK(std::abs(yaw) <= (family == RigFamily::wild ? 8.6 : 2.6));  // nominal <= 0.5 deg + jitter
      CHECK(!rig.lidars.empty());
      for (const LidarModel& l : rig.lidars) CHECK((l.elevations_deg.size() == 32 || l.elevations_deg.size() == 64));
      if (family == RigFamily::waymo5) {
        CHECK(rig.lidars[0].elevations_deg.size() == 64);
        for (const CameraModel& c : rig.cameras) CHECK(c.cam_to_ego.R.col(2).x > -0.2);  // no rear coverage
      }
      if (family == RigFamily::av2_7) {
        CHECK(rig.lidars.size() == 2);
        CHECK(rig.cameras[0].height > rig.cameras[0].width);  // portrait front camera
      }
    }
  // Jitter: two scenes of the same family differ, the same seed does not.
  const Rig a = make_rig(RigFamily::nuscenes6, 1, 56), b = make_rig(RigFamily::nuscenes6, 2, 56), a2 = make_rig(RigFamily::nuscenes6, 1, 56);
  CHECK(a.cameras[1].fx != b.cameras[1].fx);
  CHECK(a.cameras[1].fx == a2.cameras[1].fx);
  CHECK(std::abs(a.cameras[1].fx / b.cameras[1].fx - 1) < 0.062);  // focal jitter +-3 % each
}

TEST_CASE("synth/rig/splits_hold_out_one_family") {
  int counts[3] = {0, 0, 0};
  std::set<std::string> train_families;
  for (int64_t i = 0; i < 64; ++i) {
    const Split s = split_of(i);
    ++counts[int(s)];
    if (family_of(i) == kHeldOutFamily) CHECK(s == Split::heldout);
    else CHECK(s != Split::heldout);
    if (s == Split::train) train_families.insert(family_name(family_of(i)));
  }
  CHECK(counts[int(Split::heldout)] == 16);
  CHECK(counts[int(Split::val)] == 12);
  CHECK(train_families == std::set<std::string>{"av2_7", "nuscenes6", "wild"});
  CHECK(sample_seed(1, 2) != sample_seed(1, 3));
  CHECK(sample_seed(1, 2) != sample_seed(2, 2));
}

TEST_CASE("synth/rig/bad_input") {
  CHECK_THROWS_WITH_AS(make_rig(RigFamily::nuscenes6, 0, 4), doctest::Contains("short side 4 px"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(family_from_name("kitti"), doctest::Contains("unknown rig family \"kitti\""), std::invalid_argument);
  CHECK(family_from_name("av2_7") == RigFamily::av2_7);
  SynthConfig c;
  c.ssaa = 0;
  CHECK_THROWS_WITH_AS(c.validate(), doctest::Contains("ssaa 0"), std::invalid_argument);
  c = SynthConfig{};
  c.image_short_side = 2;
  CHECK_THROWS_WITH_AS(generate_sample(1, 0, c), doctest::Contains("image_short_side 2"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(generate_sample(1, -1), doctest::Contains("negative sample index"), std::invalid_argument);
}

#pragma once
// The procedural street scene (domain.md 5.3): an analytic height-field ground with roads, curbs,
// sidewalks and terrain, plus analytic primitives (oriented boxes, vertical and axle cylinders,
// ellipsoids) for buildings, cars, poles, trees, pedestrians, cones and barriers.
//
// Frames: the scene is built in a "world" frame (z up, x roughly along the main road, the ego
// rear axle above the world origin). The ego frame (x forward, y left, z up, origin at the rear
// axle on the ground) differs from it by the ego's pitch/roll (suspension, +-1 deg) and yaw
// relative to the road: `ego_to_world` maps ego points to world points. Sensors and ground truth
// live in the ego frame; the ray caster converts rays into the world frame.
#include <cstdint>
#include <string>
#include <vector>

#include "data/synth/geometry.h"

namespace vigt::synth {

// Surface materials: they pick the texture, the LiDAR reflectivity and the glass dropout.
enum class Material : uint8_t {
  asphalt, sidewalk, terrain,                       // ground (lane paint is a texture of asphalt)
  building, car_paint, car_glass, tire, pole, sign,
  trunk, foliage, pedestrian, cone, barrier, ego,
  count
};

// Occ3D / nuScenes-lidarseg class ids used by the ground truth (domain.md 5.3).
namespace label {
constexpr uint8_t barrier = 1, car = 4, pedestrian = 7, traffic_cone = 8, truck = 10, road = 11,
                  sidewalk = 13, terrain = 14, manmade = 15, vegetation = 16, free = 17;
}

enum class ShapeKind : uint8_t {
  box,          // half extents (hx, hy, hz) in the primitive's yawed frame
  cylinder_z,   // vertical: radius = half.x, half height = half.z
  cylinder_y,   // axle along the local y axis (wheels): radius = half.x, half width = half.y
  ellipsoid,    // radii (hx, hy, hz)
};

struct Primitive {
  ShapeKind shape = ShapeKind::box;
  Material material = Material::building;
  uint8_t semantic = label::manmade;
  Vec3 center;          // world frame, metres
  double cos_yaw = 1, sin_yaw = 0;  // rotation about world z of the local frame
  Vec3 half;            // see ShapeKind
  Vec3 color{0.5, 0.5, 0.5};  // linear albedo
  Vec3 color2{0.1, 0.1, 0.1}; // secondary albedo: car cabin roof paint, trousers, building windows
  uint32_t texture_seed = 0;
  // Building facades: floor height and window width (metres); unused by other materials.
  float floor_height = 3.0f, window_width = 1.2f;
  double base_z = 0;    // world z of the object's base (facade texture origin)

  // World point -> local (yawed, centred) frame.
  Vec3 to_local(const Vec3& p) const {
    const double dx = p.x - center.x, dy = p.y - center.y;
    return {cos_yaw * dx + sin_yaw * dy, -sin_yaw * dx + cos_yaw * dy, p.z - center.z};
  }
  Vec3 dir_to_local(const Vec3& d) const { return {cos_yaw * d.x + sin_yaw * d.y, -sin_yaw * d.x + cos_yaw * d.y, d.z}; }
  Vec3 dir_to_world(const Vec3& d) const { return {cos_yaw * d.x - sin_yaw * d.y, sin_yaw * d.x + cos_yaw * d.y, d.z}; }
  bool contains(const Vec3& world_point) const;
  // +1 when every point within `margin` of world_point is inside, -1 when every such point is
  // outside, 0 when undecided (near the surface, or an ellipsoid: not classified).
  int classify(const Vec3& world_point, double margin) const;
  // The point of the solid primitive nearest to world_point (world frame); world_point itself
  // when it is inside. Exact for boxes and cylinders; ellipsoids by Newton on the Lagrange
  // multiplier (converges monotonically, to ~1e-12 m).
  Vec3 closest_point(const Vec3& world_point) const;
  // Axis-aligned bounds in the world frame.
  void world_bounds(Vec3& lo, Vec3& hi) const;
};

// A straight road corridor: centre line through `origin` along direction angle `heading`.
struct Road {
  double ox = 0, oy = 0;        // world xy of a point on the centre line, metres
  double ux = 1, uy = 0;        // unit direction along the road
  double width = 8;             // kerb to kerb, metres
  double sidewalk_left = 3, sidewalk_right = 3;  // metres, beyond each kerb
  int lanes = 2;
  bool solid_centre = false;    // solid (vs dashed) line between the two directions
  bool cross = false;           // a cross street (no lane lines inside the main road)
  bool crosswalks = false;      // zebra stripes on the main road beside this cross street
  double s_of(double x, double y) const { return (x - ox) * ux + (y - oy) * uy; }
  double lat_of(double x, double y) const { return -(x - ox) * uy + (y - oy) * ux; }
};

enum class GroundRegion : uint8_t { road, sidewalk, terrain };

// z = h(x, y) in the world frame: a gentle slope, low-frequency waves, the road crown, and the
// sidewalks and terrain raised by the curb height.
struct Ground {
  double slope_x = 0, slope_y = 0;        // dz/dx, dz/dy
  struct Wave { double kx, ky, amp, phase; };
  std::vector<Wave> waves;                // amp in metres, k in rad/m
  double crown = 0.08;                    // road centre above its edges, metres
  double curb = 0.15;                     // sidewalk above the road edge, metres
  double offset = 0;                      // makes h(0, 0) = 0
  std::vector<Road> roads;                // [0] is the main road
  double lipschitz = 0.1;                 // bound on |grad h| away from curbs (smooth parts)
  double h_min = -1, h_max = 1;           // bounds of h over the whole world

  // Smooth part only (slope + waves + offset), and its exact gradient (dz/dx, dz/dy).
  double base(double x, double y) const;
  void base_gradient(double x, double y, double& gx, double& gy) const;
  // The roads' relief on top of it: the crown on a road, the curb height off every road.
  double relief(double x, double y) const;
  // Full surface height (base + relief) and the region it belongs to.
  double height(double x, double y) const;
  GroundRegion region(double x, double y) const;
  // Index of the first road containing (x, y) kerb to kerb, or -1.
  int road_at(double x, double y) const;
};

struct Sun {
  Vec3 direction{0, 0, 1};  // world frame, unit, pointing towards the sun
  double intensity = 1.0;   // direct light scale
  double ambient = 0.3;     // sky light scale
};

struct Scene {
  uint64_t seed = 0;
  Rigid ego_to_world;                 // ego frame -> world frame
  Rigid world_to_ego;
  Ground ground;
  std::vector<Primitive> primitives;
  Sun sun;
  Vec3 sky_zenith{0.25, 0.4, 0.8}, sky_horizon{0.7, 0.78, 0.9};  // linear colours
  double fog_distance = 400;          // metres (attenuation length)
  double world_half_extent = 60;      // content lies in [-60, 60]^2 around the ego (world xy)

  // Counts per kind, for tests and the scene index.
  int num_buildings = 0, num_cars = 0, num_trucks = 0, num_poles = 0, num_trees = 0, num_pedestrians = 0,
      num_cones = 0, num_barriers = 0;
};

// Generates the scene of one sample from its sample seed (see sample.h for how the seed is built).
//   sample_seed: 64-bit key; everything drawn here is a pure function of it.
// Deterministic and thread-safe (no global state).
Scene generate_scene(uint64_t sample_seed);

}  // namespace vigt::synth

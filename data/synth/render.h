#pragma once
// Camera image renderer (domain.md 5.5): one primary ray per pixel (or ssaa x ssaa sub-pixels),
// metric-UV textures, Lambert shading with a hard sun shadow, a sky gradient with sun glow, weak
// fog, then per-camera exposure, white balance, vignetting, sensor noise, gamma and 8-bit
// quantization. Also the surface description the LiDAR simulator shares (albedo, reflectivity).
#include <cstdint>

#include "data/synth/raycast.h"
#include "data/synth/rig.h"
#include "tensor/tensor.h"

namespace vigt::synth {

// What a ray sees where it hits: everything here is a pure function of the hit and the scene.
struct SurfaceSample {
  Vec3 albedo;               // linear RGB in [0, 1]
  double reflectivity = 0.2; // LiDAR reflectivity rho in [0, 1] (lane paint high, asphalt low)
  bool glass = false;        // car glass: LiDAR returns drop with p = 0.5
};
SurfaceSample sample_surface(const Scene& scene, const Hit& hit, const Vec3& world_point);

struct RenderOptions {
  int ssaa = 1;               // sub-pixels per axis (box filter); 1 = none, 2 = 4 rays per pixel
  double max_distance = 250;  // metres; farther rays see fogged sky
};

// Renders one camera.
//   caster:     ray caster of the scene
//   camera:     intrinsics (pixels) and cam_to_ego; the image is camera.height x camera.width
//   camera_key: 64-bit key of this camera's random stream (exposure, white balance, noise)
// Returns u8 [3, H, W] RGB, contiguous.
Tensor render_camera(const RayCaster& caster, const CameraModel& camera, uint64_t camera_key,
                     const RenderOptions& options = {});

// Depth image with the same rays (one per pixel centre (i + 0.5, j + 0.5), no ssaa).
// Returns f32 [H, W]: camera-frame z of the first surface in metres, 0 where the ray sees sky.
Tensor render_depth(const RayCaster& caster, const CameraModel& camera, double max_distance = 250);

// Camera ray through the continuous pixel coordinate (u, v) (pixel centres at i + 0.5):
// origin and unit direction in the ego frame.
void camera_ray(const CameraModel& camera, double u, double v, Vec3& origin, Vec3& direction);

}  // namespace vigt::synth

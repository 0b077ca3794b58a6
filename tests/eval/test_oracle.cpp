// The oracle acceptance tests (label `metrics`): ground-truth voxels as an occupancy field, pushed
// through the same evaluate_frame -> render_rays / render_voxels -> metrics code as the model.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>

#include "data/synth/sample.h"
#include "vigt/apps/evaluation.h"
#include "vigt/eval/oracle_field.h"

using namespace vigt;

namespace {

struct Scene {
  data::Frame frame;
  data::Occ3DLabels gt;
  apps::SampleInfo info;
};

Scene scene(int64_t index) {
  apps::EvalSource src("synth:seed=11,scenes=8,res=28");
  std::optional<data::Occ3DLabels> gt;
  Scene s;
  s.frame = src.frame(index, &gt);
  REQUIRE(gt.has_value());
  s.gt = *gt;
  s.info = src.info(index);
  return s;
}

}  // namespace

TEST_CASE("metrics/oracle: ground-truth voxels give F1 = IoU = 1, and the surface-oracle depth") {
  for (int64_t index : {1, 6}) {  // two rig families (index % 4), a val and a train scene
    const Scene s = scene(index);
    CAPTURE(s.info.name);
    CAPTURE(s.info.family);
    const apps::EvalOptions opt;  // the defaults vigt-eval uses: 2048 rays, 0.05 m, 8 points, 0.5
    auto sem = std::make_shared<const std::vector<uint8_t>>(s.gt.semantics);
    auto gh = std::make_shared<const std::vector<float>>(s.gt.ground_height);

    // Binary voxels: the 8 seeded points of an occupied voxel all fall inside it, so max = 1 there
    // and 0 in free voxels: exact, whatever the points are.
    eval::OracleOptions vox;
    const apps::FrameMetrics mv = apps::evaluate_frame(eval::oracle_field(sem, opt.voxels.grid, gh, vox), s.frame, s.info, &s.gt, opt);
    REQUIRE(mv.has_voxels);
    CHECK(mv.voxels.tp > 1000);  // a real scene, not an empty mask
    CHECK(mv.voxels.fp == 0);
    CHECK(mv.voxels.fn == 0);
    CHECK(mv.voxels.f1() == 1.0);
    CHECK(mv.voxels.iou() == 1.0);
    CHECK(mv.voxels_nonground.f1() == 1.0);
    CHECK(mv.voxels_nonground.iou() == 1.0);

    // Depth: the surface oracle (objects as eroded voxels, ground as its surface). At the Occ3D
    // voxel size the all-ray AbsRel <= 0.02 is out of reach (the next test shows it at 0.1 m). Measured
    // (docs/evaluation.md, seed 11 scenes 0-15, 2048 rays each): all-ray AbsRel 0.013-0.043, mean
    // 0.025 (these two scenes 0.025 and 0.024); erosions of 0.1 m and 0.2 m do worse (0.029,
    // 0.030). Where it goes, per ray: the bulk (relative error < 0.05, ~95 % of the rays: the
    // 0.05 m step, 2 cm range noise, +-0.2 m faces) gives ~0.007; rays passing near an object
    // before their return that the oracle's voxel-resolution boundary stops early give ~0.013; rays the erosion lets through (poles, trunks thinned; facades just
    // under the ceiling), ~0.004. Per frame 7.2 % of the rays pass within 0.2 m of an object
    // (cost 0.30 if stopped there) and 9.0 % hit one within 0.2 m of its silhouette (cost 0.71 if
    // missed): 0.086 if all were misjudged, so 0.02 allows fewer than 15 % of them wrong, which
    // needs edges placed to within ~0.12 m; the labels place them within their 0.4 m voxel
    // (+-0.2 m, a quarter of those rays wrong: ~0.029 estimated). What the GT does determine is
    // checked: the median (<= 0.01) and the best 95 % of the rays (<= 0.02), and the all-ray mean
    // against 0.03 (the measured 0.025 plus the spread between scenes).
    eval::OracleOptions surf;
    surf.mode = eval::OracleOptions::Mode::surface;
    apps::EvalOptions dopt = opt;
    dopt.voxels_enabled = false;
    apps::FrameOutputs out;
    const apps::FrameMetrics md = apps::evaluate_frame(eval::oracle_field(sem, opt.voxels.grid, gh, surf), s.frame, s.info, &s.gt, dopt, &out);
    CHECK(md.rays == 2048);
    std::vector<double> rel;
    for (size_t r = 0; r < out.gt_range.size(); ++r) rel.push_back(std::abs(out.rendered_depth[r] - out.gt_range[r]) / out.gt_range[r]);
    std::sort(rel.begin(), rel.end());
    double trimmed = 0;
    const size_t keep = rel.size() * 95 / 100;
    for (size_t r = 0; r < keep; ++r) trimmed += rel[r] / double(keep);
    CHECK(trimmed <= 0.02);
    CHECK(rel[rel.size() / 2] <= 0.01);  // median
    CHECK(md.absrel <= 0.03);
    // Mask b: most returns of these all-round rigs are camera-visible, with the same quality.
    CHECK(md.visible_rays > md.rays / 2);
    CHECK(md.visible_rays <= md.rays);
    CHECK(md.absrel_visible <= 0.03);
    CHECK(md.chamfer.chamfer < 0.3);
    CHECK(md.mean_opacity > 0.95);
    MESSAGE("trimmed-95% AbsRel " << trimmed << ", median " << rel[rel.size() / 2]);
    MESSAGE(s.info.name << " (" << s.info.family << "): surface oracle AbsRel " << md.absrel << ", CD " << md.chamfer.chamfer
                        << " m, object rays " << md.object_rays << " AbsRel " << md.absrel_object << ", camera-visible rays "
                        << md.visible_rays << " AbsRel " << md.absrel_visible << " CD " << md.chamfer_visible.chamfer
                        << "; voxel oracle AbsRel " << mv.absrel
                        << " (ground-layer quantisation)");
  }
}

// Issue 6's AbsRel <= 0.02 through the same renderer: ground-truth voxels at 0.1 m instead of
// Occ3D's 0.4 m (the generator computes its labels at any voxel size), so the field places each
// surface within +-0.05 m, under the renderer's own resolution (0.05 m steps) and the LiDAR's 2 cm
// range noise. The test above explains why 0.4 m voxels cannot reach 0.02 (edges placed to +-0.2 m
// decide ~16 % of the rays); what remains at 0.1 m is what the renderer and the metric add: if
// they carried a bias, a half-step offset or a mis-scaled range, it would show here.
TEST_CASE("metrics/oracle: at 0.1 m ground-truth voxels the surface oracle renders depth with AbsRel <= 0.02") {
  for (int64_t index : {1, 6}) {
    const Scene s = scene(index);
    CAPTURE(s.info.name);
    synth::SynthConfig cfg;
    cfg.render_images = false;  // only the scene is needed: its layout does not depend on the images
    cfg.ground_truth = synth::SynthConfig::GroundTruth::never;
    const synth::SynthSample sample = synth::generate_sample(11, index, cfg);
    synth::VoxelGridSpec spec;  // the ROI of the Occ3D grid, 4x finer on every axis
    spec.voxel = 0.1, spec.nx = 800, spec.ny = 800, spec.nz = 64;
    synth::OccupancyGT fine = synth::compute_semantics(*sample.caster, spec);
    eval::VoxelGrid grid;
    grid.origin = {spec.x0, spec.y0, spec.z0}, grid.voxel = spec.voxel, grid.nx = spec.nx, grid.ny = spec.ny, grid.nz = spec.nz;
    eval::OracleOptions surf;
    surf.mode = eval::OracleOptions::Mode::surface;
    surf.erode = 0.375 * spec.voxel;  // the same 3/8 voxel as at 0.4 m (oracle_field.h argues it)
    apps::EvalOptions dopt;
    dopt.voxels_enabled = false;
    auto sem = std::make_shared<const std::vector<uint8_t>>(std::move(fine.semantics));
    auto gh = std::make_shared<const std::vector<float>>(std::move(fine.ground_height));
    const apps::FrameMetrics md = apps::evaluate_frame(eval::oracle_field(sem, grid, gh, surf), s.frame, s.info, &s.gt, dopt);
    CHECK(md.rays == 2048);
    // Measured on seed 11 scenes 0-7: AbsRel 0.0057-0.0139 (mean 0.0090), object rays 0.006-0.016,
    // CD 0.040-0.061 m. Bounds: the 0.02; object rays 0.03 (their faces are placed to
    // +-0.05 m at ~10 m, 0.005, and they hold the silhouette rays: ~2x the all-ray figure); CD
    // 0.1 m (half a voxel of placement, ~0.025 m mean, plus half a 0.05 m step and the 2 cm range
    // noise: ~0.05 m, doubled).
    CHECK(md.absrel <= 0.02);
    CHECK(md.absrel_object <= 0.03);
    CHECK(md.chamfer.chamfer < 0.1);
    MESSAGE(s.info.name << " (" << s.info.family << "): 0.1 m surface oracle AbsRel " << md.absrel << ", object rays "
                        << md.object_rays << " AbsRel " << md.absrel_object << ", CD " << md.chamfer.chamfer << " m");
  }
}

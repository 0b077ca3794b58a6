// vigt-synth: writes the procedural synthetic dataset (docs/synthetic-data.md).
//
//   vigt-synth --seed S --scenes N --out DIR      N scenes in the load_frame() layout + scenes.json
//   vigt-synth --preview --seed S --out FILE.png  cameras next to LiDAR and ground-truth BEVs
//
// The same command always writes the same bytes, whatever --threads is.
#include <CLI/CLI.hpp>

#include <cstdio>
#include <exception>
#include <filesystem>
#include <iostream>

#include "data/synth/writer.h"

int main(int argc, char** argv) {
  CLI::App app{"vigt-synth: deterministic procedural multi-rig street scenes (cameras, LiDAR, Occ3D-style ground truth)"};
  uint64_t seed = 0;
  int64_t scenes = 0, scene = 0;
  std::string out;
  bool preview = false;
  int threads = 0;
  vigt::synth::SynthConfig config;
  std::string gt = "validation";
  app.add_option("--seed", seed, "dataset seed (every byte written is a function of it)")->required();
  app.add_option("--scenes", scenes, "number of scenes to write (scene_000000 .. N-1)")->check(CLI::PositiveNumber);
  app.add_option("--out", out, "output folder (dataset) or PNG file (--preview)")->required();
  app.add_flag("--preview", preview, "write a preview PNG of one scene instead of a dataset");
  app.add_option("--scene", scene, "scene index for --preview (default 0)")->check(CLI::NonNegativeNumber);
  app.add_option("--threads", threads, "worker threads, 0 = all cores (output does not depend on it)")->check(CLI::NonNegativeNumber);
  app.add_option("--short-side", config.image_short_side, "rendered image short side in pixels (default 56)")->check(CLI::Range(8, 4096));
  app.add_option("--ssaa", config.ssaa, "anti-aliasing sub-pixels per axis (default 1 = off)")->check(CLI::Range(1, 8));
  app.add_option("--azimuth-steps", config.lidar_azimuth_steps, "LiDAR rays per ring per turn, 0 = rig default")->check(CLI::Range(0, 65536));
  app.add_option("--ground-truth", gt, "which scenes get occupancy.npz: validation (val + heldout), always, never")
      ->check(CLI::IsMember({"validation", "always", "never"}));
  CLI11_PARSE(app, argc, argv);
  config.ground_truth = gt == "always" ? vigt::synth::SynthConfig::GroundTruth::always
                        : gt == "never" ? vigt::synth::SynthConfig::GroundTruth::never
                                        : vigt::synth::SynthConfig::GroundTruth::validation;
  try {
    if (preview) {
      config.ground_truth = vigt::synth::SynthConfig::GroundTruth::always;
      const auto sample = vigt::synth::generate_sample(seed, scene, config);
      vigt::synth::write_png(out, vigt::synth::render_preview(sample));
      std::printf("vigt-synth: preview of %s (%s, %s) written to %s\n", sample.name.c_str(),
                  vigt::synth::family_name(sample.family), vigt::synth::split_name(sample.split), out.c_str());
      return 0;
    }
    if (scenes < 1) {
      std::cerr << "vigt-synth: --scenes N (N >= 1) is required unless --preview is given\n";
      return 2;
    }
    vigt::synth::write_dataset(seed, scenes, out, config, threads);
    std::printf("vigt-synth: %lld scenes of seed %llu written to %s\n", static_cast<long long>(scenes),
                static_cast<unsigned long long>(seed), out.c_str());
  } catch (const std::exception& e) {
    std::cerr << "vigt-synth: " << e.what() << "\n";
    return 1;
  }
  return 0;
}

#pragma once
// vigt-report: one self-contained HTML page for a training run folder (no network, no script):
// the curves of metrics.jsonl as inline SVG, the summary and evaluation tables, the renders as
// base64 data URIs, and the run's config.
//
// What it reads from RUN_DIR (vigt-train writes the first three; vigt-eval / vigt-render the rest):
//   metrics.jsonl   one JSON object per step: step, loss, lr, grad_norm, time_s, samples_per_s,
//                   gflops, mfu, skipped, and val_loss on validation steps (required)
//   summary.json    steps, final_loss, best_val_loss, seconds, ... (optional: the run may be going on)
//   config.json     the run's model + train config (optional)
//   eval.json       vigt-eval --json output: {metric: {family: value, ..., overall: value}, per_frame: [...]}
//                   (optional; --eval names another file)
//   **/*.png        renders, e.g. renders/<scene>/occupancy.png from vigt-render --out RUN_DIR/renders
//                   (optional; grouped by folder)
#include <array>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace vigt::apps::report {

// The page layout is fixed, so a test (and a person comparing two reports) knows where each chart
// is: chart i sits at (chart_x(i), chart_y(i)) in page pixels, kChartWidth x kChartHeight, two per row.
inline constexpr int kPageWidth = 1200;
inline constexpr int kHeaderHeight = 96;
inline constexpr int kChartWidth = 560;
inline constexpr int kChartHeight = 300;
inline constexpr int kChartGapX = 32, kChartGapY = 24, kChartLeft = 24;
// The plot area inside a chart (the rest holds the title, the axes and their labels).
inline constexpr int kPlotLeft = 70, kPlotRight = 16, kPlotTop = 34, kPlotBottom = 40;
inline constexpr int chart_x(int i) { return kChartLeft + (i % 2) * (kChartWidth + kChartGapX); }
inline constexpr int chart_y(int i) { return kHeaderHeight + (i / 2) * (kChartHeight + kChartGapY); }
// The charts, in page order.
inline constexpr std::array<const char*, 6> kChartTitles = {"training loss", "validation loss", "learning rate",
                                                            "gradient norm (before clipping)", "throughput (samples/s)",
                                                            "model FLOP utilisation (% of train.peak_gflops)"};
inline constexpr int kChartCount = int(kChartTitles.size());
// Every curve's stroke colour (first series; a test looks for it inside the plot area).
inline constexpr const char* kCurveColour = "#1f77b4";
inline constexpr std::array<unsigned char, 3> kCurveRgb = {0x1f, 0x77, 0xb4};

struct Render {
  std::string group;  // the folder relative to RUN_DIR ("renders/scene-0003"), "." for RUN_DIR itself
  std::string name;   // file name
  std::string png;    // the file's bytes
};

struct RunData {
  std::filesystem::path dir;
  std::vector<nlohmann::json> metrics;  // one per step, sorted by step (the last line wins for a step)
  std::optional<nlohmann::json> summary, config, eval;
  std::vector<Render> renders;
  std::vector<std::string> warnings;  // files skipped, lines cut by a crash, ...
};

struct ReadOptions {
  std::filesystem::path eval_json;  // empty: RUN_DIR/eval.json when present
  int max_render_groups = 4;        // folders of renders embedded (each holds one frame's PNGs)
};

// Reads a run folder. Throws std::runtime_error naming the file (and line) for a missing folder, a
// missing or empty metrics.jsonl, a line that is not a JSON object with a numeric "step", or a JSON
// file that does not parse. A last metrics line cut short (a crash mid-write) is a warning.
RunData read_run(const std::filesystem::path& dir, const ReadOptions& options = {});

// One chart: an inline <svg> of kChartWidth x kChartHeight with axes, ticks and one polyline per series.
struct Series {
  std::string label, colour;
  std::vector<double> x, y;  // non-finite points are left out
  bool markers = false;      // dots at the points (sparse series such as validation)
  double opacity = 1.0;
};
std::string svg_chart(const std::string& title, const std::string& x_label, const std::vector<Series>& series,
                      const std::string& empty_message = "no data");

// The whole page.
std::string report_html(const RunData& run);

// Standard base64 (RFC 4648, with padding), for data URIs.
std::string base64(const std::string& bytes);
// &, <, >, " escaped.
std::string html_escape(const std::string& text);

}  // namespace vigt::apps::report

// vigt-report: a training run as one page to look at (vigt/apps/report.h says what it reads).
//
//   vigt-report RUN_DIR [--eval FILE] [--out FILE] [--max-render-groups N]
//
// Writes RUN_DIR/report.html: self-contained (curves as inline SVG, renders as data URIs, no script,
// nothing fetched), so it can be mailed or opened from any folder.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <fstream>

#include "vigt/apps/report.h"

namespace fs = std::filesystem;
using namespace vigt::apps;

int main(int argc, char** argv) {
  CLI::App app{"vigt-report: RUN_DIR/report.html from a vigt-train run (curves, tables, renders, config)"};
  std::string run_dir, eval_json, out;
  int max_groups = 4;
  app.add_option("RUN_DIR", run_dir, "the vigt-train --out folder")->required();
  app.add_option("--eval", eval_json, "vigt-eval --json output (default: RUN_DIR/eval.json when present)");
  app.add_option("--out", out, "page to write (default: RUN_DIR/report.html)");
  app.add_option("--max-render-groups", max_groups, "folders of PNG renders to embed");
  CLI11_PARSE(app, argc, argv);
  try {
    report::ReadOptions options;
    options.eval_json = eval_json;
    options.max_render_groups = max_groups;
    const report::RunData run = report::read_run(run_dir, options);
    const std::string html = report::report_html(run);
    const fs::path path = out.empty() ? fs::path(run_dir) / "report.html" : fs::path(out);
    const fs::path tmp = path.string() + ".tmp";
    {
      std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
      f << html;
      if (!f) throw std::runtime_error(tmp.string() + ": cannot write");
    }
    fs::rename(tmp, path);
    for (const auto& w : run.warnings) std::fprintf(stderr, "vigt-report: note: %s\n", w.c_str());
    std::printf("%s: %zu steps, %zu renders%s, %.1f KiB\n", path.string().c_str(), run.metrics.size(), run.renders.size(),
                run.eval ? ", evaluation" : "", double(html.size()) / 1024);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "vigt-report: error: %s\n", e.what());
    return 1;
  }
}

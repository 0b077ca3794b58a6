// The page of a real run: vigt-train (micro, validation every 4 steps), vigt-eval --json and
// vigt-render into the run folder, then vigt-report (the fixture tests/report/make_run.cmake). The
// page must hold what it promises, and headless Chromium must draw every chart, without a console
// message, from the file alone.
#include <doctest/doctest.h>
#include <stb/stb_image.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

#include "vigt/apps/report.h"

namespace fs = std::filesystem;
using namespace vigt::apps::report;

namespace {

const fs::path kRun = VIGT_REPORT_RUN_DIR;

std::string read(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  REQUIRE_MESSAGE(in, p.string() << ": cannot read (did the fixture report/make_run run?)");
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

size_t count(const std::string& text, const std::string& what) {
  size_t n = 0;
  for (size_t at = text.find(what); at != std::string::npos; at = text.find(what, at + 1)) ++n;
  return n;
}

std::string shell_quote(const std::string& s) {
  std::string out = "'";
  for (char c : s) out += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return out + "'";
}

}  // namespace

TEST_CASE("report/the page of a real run holds its curves, tables, renders and config, and fetches nothing") {
  const std::string html = read(kRun / "report.html");
  CHECK(count(html, "<svg") == size_t(kChartCount));
  for (int i = 0; i < kChartCount; ++i) {
    CHECK(html.find("id=\"chart" + std::to_string(i) + "\" style=\"left:" + std::to_string(chart_x(i)) + "px;top:" +
                    std::to_string(chart_y(i)) + "px\"") != std::string::npos);
    CHECK(html.find(kChartTitles[size_t(i)]) != std::string::npos);
  }
  // The run validated at steps 3, 7, 11, 15: the validation chart has its four markers.
  const size_t val = html.find("id=\"chart1\""), val_end = html.find("</svg>", val);
  CHECK(count(html.substr(val, val_end - val), "<circle") == 4);
  // Every PNG vigt-render wrote is embedded, byte for byte.
  size_t pngs = 0;
  for (const auto& e : fs::recursive_directory_iterator(kRun / "renders"))
    if (e.path().extension() == ".png") {
      ++pngs;
      CHECK_MESSAGE(html.find(base64(read(e.path()))) != std::string::npos, e.path().string() << " is not embedded");
    }
  CHECK(pngs >= 5);
  CHECK(count(html, "data:image/png;base64,") == pngs);
  // Tables: the summary's steps, vigt-eval's metrics per family, the config.
  const auto summary = nlohmann::json::parse(read(kRun / "summary.json"));
  CHECK(html.find("<td>steps</td><td>" + std::to_string(summary["steps"].get<int>()) + "</td>") != std::string::npos);
  CHECK(html.find("Evaluation (vigt-eval)") != std::string::npos);
  CHECK(html.find("<td>absrel</td>") != std::string::npos);
  CHECK(html.find(html_escape("\"val_every\": 4")) != std::string::npos);
  // Self-contained: no script, no stylesheet link, no URL of any kind.
  for (const char* bad : {"<script", "<link", "http:", "https:", "file:", "src=\"/", "url("}) CHECK_MESSAGE(html.find(bad) == std::string::npos, bad);
}

TEST_CASE("report/headless Chromium draws every chart of the page, with no console message") {
  if (std::system("command -v chromium >/dev/null 2>&1") != 0) {
    MESSAGE("chromium is not installed (Debian package 'chromium', in .ci/install-deps.sh): screenshot check skipped");
    return;
  }
  const fs::path shot = kRun / "report-screenshot.png", log = kRun / "report-chromium.log", profile = kRun / "chromium-profile";
  fs::remove(shot);
  const int rows = (kChartCount + 1) / 2;
  const int width = kPageWidth, height = kHeaderHeight + rows * (kChartHeight + kChartGapY);
  // Console errors: --enable-logging=stderr prints every console message (console.*, uncaught
  // exceptions, fetches the browser blocked) as an INFO:CONSOLE line with its source, which
  // --dump-dom would not show. The page has no script, so any such line is a fault. Chromium does
  // not log a failed <img> or <script> load there; the test above rules those out (no URL at all).
  // Device scale 1: screenshot pixels are page pixels, where report.h puts the charts.
  const std::string cmd = "timeout 120 chromium --headless --disable-gpu --no-sandbox --hide-scrollbars --force-device-scale-factor=1"
                          " --user-data-dir=" + shell_quote(profile.string()) + " --window-size=" + std::to_string(width) + "," +
                          std::to_string(height) + " --screenshot=" + shell_quote(shot.string()) +
                          " --enable-logging=stderr --v=0 " + shell_quote("file://" + fs::absolute(kRun / "report.html").string()) +
                          " >" + shell_quote(log.string()) + " 2>&1";
  const int rc = std::system(cmd.c_str());
  const std::string output = read(log);  // read here: a doctest message must not itself assert
  REQUIRE_MESSAGE(rc == 0, "chromium failed: " << output);
  std::istringstream lines(output);
  for (std::string line; std::getline(lines, line);)
    CHECK_MESSAGE(line.find(":CONSOLE") == std::string::npos, "console message: " << line);

  int w = 0, h = 0, c = 0;
  unsigned char* px = stbi_load(shot.string().c_str(), &w, &h, &c, 3);
  REQUIRE_MESSAGE(px, shot.string() << ": not a readable PNG");
  CHECK(w == width);
  CHECK(h == height);
  for (int i = 0; i < kChartCount; ++i) {
    // Inside the chart's plot area: pixels that are not white (the SVG was drawn at all: its grid,
    // curve, markers; the page background #f6f6f6 does not count) and pixels of the curve's colour
    // (the data was drawn; anti-aliasing blends the line's edges: within 40 per channel). A 2 px
    // polyline across the 474 px plot covers ~900 such pixels (665..1267 measured); an empty chart none.
    int64_t ink = 0, curve = 0;
    for (int y = chart_y(i) + kPlotTop + 2; y < chart_y(i) + kChartHeight - kPlotBottom - 2 && y < h; ++y)
      for (int x = chart_x(i) + kPlotLeft + 2; x < chart_x(i) + kChartWidth - kPlotRight - 2 && x < w; ++x) {
        const unsigned char* p = px + 3 * (size_t(y) * size_t(w) + size_t(x));
        if (p[0] < 245 || p[1] < 245 || p[2] < 245) ++ink;
        if (std::abs(p[0] - kCurveRgb[0]) < 40 && std::abs(p[1] - kCurveRgb[1]) < 40 && std::abs(p[2] - kCurveRgb[2]) < 40) ++curve;
      }
    const std::string title = kChartTitles[size_t(i)];
    CAPTURE(title);
    MESSAGE(title << ": " << ink << " non-white and " << curve << " curve-coloured pixels in the plot area");
    CHECK(ink > 500);
    // The validation chart has 4 points (3 segments + markers); the others one point per step.
    CHECK(curve > (i == 1 ? 150 : 300));
  }
  stbi_image_free(px);
}

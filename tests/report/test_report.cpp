// vigt-report's pieces on their own: base64, escaping, the SVG chart's geometry, the run reader's
// errors and warnings (tests/report/test_report_page.cpp checks the page of a real run).
#include <doctest/doctest.h>

#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <regex>
#include <string>

#include "vigt/apps/report.h"

namespace fs = std::filesystem;
using namespace vigt::apps::report;

namespace {

fs::path fresh_dir(const std::string& name) {
  const fs::path d = fs::temp_directory_path() / ("vigt-report-test-" + name + "-" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

void write(const fs::path& p, const std::string& text) {
  std::ofstream(p, std::ios::binary) << text;
}

std::string metrics_lines(int steps) {
  std::string s;
  for (int i = 0; i < steps; ++i) {
    s += "{\"step\": " + std::to_string(i) + ", \"loss\": " + std::to_string(0.7 - 0.01 * i) + ", \"lr\": 0.001, \"grad_norm\": 0.5, " +
         "\"samples_per_s\": 2.0, \"mfu\": 0.01" + (i % 4 == 3 ? ", \"val_loss\": " + std::to_string(0.65 - 0.01 * i) : std::string()) + "}\n";
  }
  return s;
}

}  // namespace

TEST_CASE("report/base64 is RFC 4648 (its test vectors)") {
  CHECK(base64("") == "");
  CHECK(base64("f") == "Zg==");
  CHECK(base64("fo") == "Zm8=");
  CHECK(base64("foo") == "Zm9v");
  CHECK(base64("foob") == "Zm9vYg==");
  CHECK(base64("fooba") == "Zm9vYmE=");
  CHECK(base64("foobar") == "Zm9vYmFy");
  CHECK(base64(std::string("\xff\x00\xfe", 3)) == "/wD+");  // high bytes and a NUL: no sign extension
}

TEST_CASE("report/html_escape escapes markup") {
  CHECK(html_escape("a<b & \"c\">") == "a&lt;b &amp; &quot;c&quot;&gt;");
}

TEST_CASE("report/svg chart maps the data onto the plot area, skips non-finite points, keeps spikes") {
  Series s{"loss", kCurveColour, {0, 1, 2, 3}, {1.0, NAN, 3.0, 2.0}};
  const std::string svg = svg_chart("t", "step", {s});
  CHECK(svg.find("<svg width=\"" + std::to_string(kChartWidth) + "\" height=\"" + std::to_string(kChartHeight) + "\"") == 0);
  const std::smatch m = [&] {
    std::smatch r;
    std::regex_search(svg, r, std::regex("<polyline[^>]*points=\"([^\"]*)\""));
    return r;
  }();
  REQUIRE(m.size() == 2);
  // Three finite points, every one inside the plot rectangle; x = 0 at its left edge, x = 3 at its right.
  std::regex pt(R"(([0-9.]+),([0-9.]+))");
  const std::string pts = m[1];
  std::vector<std::pair<double, double>> xy;
  for (std::sregex_iterator it(pts.begin(), pts.end(), pt), end; it != end; ++it) xy.push_back({std::stod((*it)[1]), std::stod((*it)[2])});
  REQUIRE(xy.size() == 3);
  CHECK(xy[0].first == doctest::Approx(kPlotLeft).epsilon(1e-3));
  CHECK(xy[2].first == doctest::Approx(kChartWidth - kPlotRight).epsilon(1e-3));
  for (auto [x, y] : xy) {
    CHECK(y >= kPlotTop);
    CHECK(y <= kChartHeight - kPlotBottom);
  }
  CHECK(xy[1].second < xy[0].second);  // y = 3 is drawn above y = 1 (SVG y grows downwards)

  // 100000 points thinned to about two per pixel column, and a single-point spike still drawn.
  Series big{"", kCurveColour, {}, {}};
  for (int i = 0; i < 100000; ++i) big.x.push_back(i), big.y.push_back(i == 54321 ? 100.0 : 1.0);
  const std::string svg2 = svg_chart("t", "step", {big});
  CHECK(svg2.size() < 60000);
  std::smatch m2;
  REQUIRE(std::regex_search(svg2, m2, std::regex("points=\"([^\"]*)\"")));
  const std::string p2 = m2[1];
  double top = 1e9;
  for (std::sregex_iterator it(p2.begin(), p2.end(), pt), end; it != end; ++it) top = std::min(top, std::stod((*it)[2]));
  CHECK(top < kPlotTop + 20);  // the spike reaches the top of the plot

  CHECK(svg_chart("t", "step", {Series{"", kCurveColour, {}, {}}}, "nothing here").find("nothing here") != std::string::npos);
}

TEST_CASE("report/read_run names the file and line of what it cannot use") {
  const fs::path d = fresh_dir("errors");
  CHECK_THROWS_WITH_AS(read_run(d / "missing"), doctest::Contains("not a folder"), std::runtime_error);
  CHECK_THROWS_WITH_AS(read_run(d), doctest::Contains("metrics.jsonl: missing"), std::runtime_error);
  write(d / "metrics.jsonl", "");
  CHECK_THROWS_WITH_AS(read_run(d), doctest::Contains("no metrics"), std::runtime_error);
  write(d / "metrics.jsonl", "{\"step\": 0, \"loss\": 1}\n{oops\n{\"step\": 2, \"loss\": 1}\n");
  CHECK_THROWS_WITH_AS(read_run(d), doctest::Contains("metrics.jsonl:2: not a JSON object"), std::runtime_error);
  write(d / "metrics.jsonl", "{\"loss\": 1}\n");
  CHECK_THROWS_WITH_AS(read_run(d), doctest::Contains("metrics.jsonl:1: expected a JSON object with an integer \"step\""), std::runtime_error);
  write(d / "metrics.jsonl", metrics_lines(3));
  write(d / "summary.json", "{\"steps\": 3,");
  CHECK_THROWS_WITH_AS(read_run(d), doctest::Contains("summary.json: not valid JSON"), std::runtime_error);
  fs::remove_all(d);
}

TEST_CASE("report/read_run: a cut last line is a warning, repeated steps keep the last, non-PNGs are skipped") {
  const fs::path d = fresh_dir("read");
  // A resumed run rewrote steps 2..3 (the later lines win); the crash cut the last line.
  write(d / "metrics.jsonl", metrics_lines(4) + "{\"step\": 2, \"loss\": 9}\n{\"step\": 3, \"lo");
  fs::create_directories(d / "renders/scene-a");
  write(d / "renders/scene-a/fake.png", "not a png at all");
  write(d / "renders/scene-a/report-screenshot.png", "\x89PNG\r\n\x1a\n");
  const RunData run = read_run(d);
  REQUIRE(run.metrics.size() == 4);
  CHECK(run.metrics[2]["loss"].get<double>() == 9);
  CHECK(run.metrics[3]["step"].get<int>() == 3);
  bool cut = false, fake = false;
  for (const auto& w : run.warnings) {
    cut = cut || w.find("metrics.jsonl:6: last line cut short") != std::string::npos;
    fake = fake || w.find("fake.png: not a PNG") != std::string::npos;
  }
  CHECK(cut);
  CHECK(fake);
  CHECK(run.renders.empty());  // the fake is skipped, the report's own screenshot is not a render
  CHECK_FALSE(run.summary);

  // The page still has all six charts, and says there is no summary.
  const std::string html = report_html(run);
  size_t charts = 0;
  for (size_t at = html.find("<svg"); at != std::string::npos; at = html.find("<svg", at + 1)) ++charts;
  CHECK(charts == size_t(kChartCount));
  CHECK(html.find("no summary.json") != std::string::npos);
  fs::remove_all(d);
}

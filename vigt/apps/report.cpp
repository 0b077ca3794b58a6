#include "vigt/apps/report.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <sstream>
#include <stdexcept>

namespace vigt::apps::report {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

std::string read_file(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  if (!in) throw std::runtime_error(p.string() + ": cannot read");
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

json read_json_file(const fs::path& p) {
  const std::string text = read_file(p);
  try {
    return json::parse(text);
  } catch (const json::parse_error& e) {
    throw std::runtime_error(p.string() + ": not valid JSON (" + e.what() + ")");
  }
}

std::vector<json> read_metrics(const fs::path& path, std::vector<std::string>& warnings) {
  if (!fs::exists(path)) throw std::runtime_error(path.string() + ": missing (is this a vigt-train run folder?)");
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path.string() + ": cannot read");
  std::vector<std::string> lines;
  for (std::string line; std::getline(in, line);) lines.push_back(line);
  std::map<int64_t, json> by_step;  // a resumed run may repeat steps: the later line wins
  for (size_t i = 0; i < lines.size(); ++i) {
    const std::string& line = lines[i];
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    const std::string where = path.string() + ":" + std::to_string(i + 1);
    json j;
    try {
      j = json::parse(line);
    } catch (const json::parse_error& e) {
      // vigt-train flushes whole lines, so only the last one can be cut (a crash mid-write).
      bool last = true;
      for (size_t k = i + 1; k < lines.size(); ++k) last = last && lines[k].find_first_not_of(" \t\r") == std::string::npos;
      if (last) {
        warnings.push_back(where + ": last line cut short (skipped)");
        continue;
      }
      throw std::runtime_error(where + ": not a JSON object (" + std::string(e.what()) + ")");
    }
    if (!j.is_object() || !j.contains("step") || !j["step"].is_number_integer())
      throw std::runtime_error(where + ": expected a JSON object with an integer \"step\"");
    const int64_t step = j["step"].get<int64_t>();  // before the move: json's operator= takes its argument by value
    by_step[step] = std::move(j);
  }
  if (by_step.empty()) throw std::runtime_error(path.string() + ": no metrics (empty file: the run has not finished a step)");
  std::vector<json> out;
  for (auto& [s, j] : by_step) out.push_back(std::move(j));
  return out;
}

// The finite value of key in j, if any (vigt-train writes non-finite numbers as null).
std::optional<double> number(const json& j, const char* key) {
  auto it = j.find(key);
  if (it == j.end() || !it->is_number()) return std::nullopt;
  const double v = it->get<double>();
  if (!std::isfinite(v)) return std::nullopt;
  return v;
}

// A "nice" tick step (1, 2 or 5 times a power of ten) giving about `target` intervals over span.
double nice_step(double span, int target) {
  const double raw = span / double(target);
  const double p = std::pow(10.0, std::floor(std::log10(raw)));
  const double f = raw / p;
  return (f < 1.5 ? 1 : f < 3.5 ? 2 : f < 7.5 ? 5 : 10) * p;
}

std::string fmt(double v) {
  if (v == 0) return "0";
  char buf[32];
  const double a = std::fabs(v);
  if (a >= 1e5 || a < 1e-3) std::snprintf(buf, sizeof buf, "%.2g", v);
  else std::snprintf(buf, sizeof buf, "%.4g", v);
  return buf;
}

std::string fmt_cell(const json& v) {
  if (v.is_null()) return "&ndash;";
  if (v.is_number_integer() || v.is_number_unsigned()) return v.dump();
  if (v.is_number()) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.4g", v.get<double>());
    return buf;
  }
  if (v.is_string()) return html_escape(v.get<std::string>());
  return html_escape(v.dump());
}

// At most ~2 points per pixel column: per bucket of consecutive points the first, min, max and last
// (in x order), so a long run's spikes survive the thinning.
void thin(std::vector<double>& x, std::vector<double>& y, size_t max_points) {
  if (x.size() <= max_points) return;
  const size_t buckets = max_points / 4, n = x.size();
  std::vector<double> tx, ty;
  for (size_t b = 0; b < buckets; ++b) {
    const size_t i0 = b * n / buckets, i1 = (b + 1) * n / buckets;
    if (i0 >= i1) continue;
    size_t lo = i0, hi = i0;
    for (size_t i = i0; i < i1; ++i) {
      if (y[i] < y[lo]) lo = i;
      if (y[i] > y[hi]) hi = i;
    }
    std::vector<size_t> keep = {i0, lo, hi, i1 - 1};
    std::sort(keep.begin(), keep.end());
    keep.erase(std::unique(keep.begin(), keep.end()), keep.end());
    for (size_t i : keep) tx.push_back(x[i]), ty.push_back(y[i]);
  }
  x.swap(tx);
  y.swap(ty);
}

const char* render_caption(const std::string& name) {
  static const std::map<std::string, const char*> captions = {
      {"occupancy.png", "occupancy from a virtual camera (height-coloured)"},
      {"depth.png", "depth along LiDAR rays: rendered | LiDAR (0-60 m)"},
      {"bev.png", "BEV feature map (channel mean)"},
      {"voxels_bev.png", "predicted voxels, highest per column"},
      {"occupancy_slice.png", "occupancy probability at z = 0.2 m"},
  };
  auto it = captions.find(name);
  if (it != captions.end()) return it->second;
  if (name.rfind("attention_bev_to_cam", 0) == 0) return "attention: BEV centre query to this camera's patches";
  if (name.rfind("attention_cam", 0) == 0) return "attention: this camera to the BEV grid";
  return "";
}

// Render order within a folder: the overview images first, attention maps last.
int render_rank(const std::string& name) {
  static const std::vector<std::string> order = {"occupancy.png", "bev.png", "voxels_bev.png", "occupancy_slice.png", "depth.png"};
  for (size_t i = 0; i < order.size(); ++i)
    if (name == order[i]) return int(i);
  return name.rfind("attention_cam", 0) == 0 ? 10 : name.rfind("attention_bev_to_cam", 0) == 0 ? 11 : 5;
}

}  // namespace

std::string base64(const std::string& bytes) {
  static const char* table = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((bytes.size() + 2) / 3 * 4);
  size_t i = 0;
  for (; i + 2 < bytes.size(); i += 3) {
    const uint32_t v = uint32_t(uint8_t(bytes[i])) << 16 | uint32_t(uint8_t(bytes[i + 1])) << 8 | uint8_t(bytes[i + 2]);
    out += table[v >> 18], out += table[(v >> 12) & 63], out += table[(v >> 6) & 63], out += table[v & 63];
  }
  if (i + 1 == bytes.size()) {
    const uint32_t v = uint32_t(uint8_t(bytes[i])) << 16;
    out += table[v >> 18], out += table[(v >> 12) & 63], out += "==";
  } else if (i + 2 == bytes.size()) {
    const uint32_t v = uint32_t(uint8_t(bytes[i])) << 16 | uint32_t(uint8_t(bytes[i + 1])) << 8;
    out += table[v >> 18], out += table[(v >> 12) & 63], out += table[(v >> 6) & 63], out += '=';
  }
  return out;
}

std::string html_escape(const std::string& text) {
  std::string out;
  out.reserve(text.size());
  for (char c : text) {
    switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      default: out += c;
    }
  }
  return out;
}

RunData read_run(const fs::path& dir, const ReadOptions& options) {
  if (!fs::is_directory(dir)) throw std::runtime_error(dir.string() + ": not a folder (expected a vigt-train run folder)");
  RunData run;
  run.dir = dir;
  run.metrics = read_metrics(dir / "metrics.jsonl", run.warnings);
  if (fs::exists(dir / "summary.json")) run.summary = read_json_file(dir / "summary.json");
  else run.warnings.push_back((dir / "summary.json").string() + ": missing (run still going, or stopped hard)");
  if (fs::exists(dir / "config.json")) run.config = read_json_file(dir / "config.json");
  const fs::path eval_path = options.eval_json.empty() ? dir / "eval.json" : options.eval_json;
  if (!options.eval_json.empty() && !fs::exists(eval_path)) throw std::runtime_error(eval_path.string() + ": missing (--eval)");
  if (fs::exists(eval_path)) run.eval = read_json_file(eval_path);

  // Renders: every PNG under the folder (report screenshots excepted), grouped by folder.
  std::map<std::string, std::vector<fs::path>> groups;
  for (auto it = fs::recursive_directory_iterator(dir, fs::directory_options::skip_permission_denied); it != fs::recursive_directory_iterator(); ++it) {
    if (it.depth() > 3) {
      it.disable_recursion_pending();
      continue;
    }
    if (!it->is_regular_file() || it->path().extension() != ".png") continue;
    const fs::path rel = fs::relative(it->path(), dir);
    if (rel.filename().string().rfind("report", 0) == 0) continue;  // our own screenshots
    groups[rel.parent_path().empty() ? "." : rel.parent_path().string()].push_back(it->path());
  }
  int used = 0;
  for (auto& [group, files] : groups) {
    if (used++ >= options.max_render_groups) {
      run.warnings.push_back("renders: " + std::to_string(groups.size()) + " folders, embedded the first " +
                             std::to_string(options.max_render_groups) + " (--max-render-groups)");
      break;
    }
    std::sort(files.begin(), files.end(), [](const fs::path& a, const fs::path& b) {
      const int ra = render_rank(a.filename().string()), rb = render_rank(b.filename().string());
      return ra != rb ? ra < rb : a.filename().string() < b.filename().string();
    });
    for (const fs::path& f : files) {
      std::string bytes = read_file(f);
      if (bytes.size() < 8 || bytes.compare(0, 8, "\x89PNG\r\n\x1a\n") != 0) {
        run.warnings.push_back(f.string() + ": not a PNG (skipped)");
        continue;
      }
      run.renders.push_back({group, f.filename().string(), std::move(bytes)});
    }
  }
  return run;
}

std::string svg_chart(const std::string& title, const std::string& x_label, const std::vector<Series>& series_in,
                      const std::string& empty_message) {
  const int W = kChartWidth, H = kChartHeight;
  const int pw = W - kPlotLeft - kPlotRight, ph = H - kPlotTop - kPlotBottom;
  std::vector<Series> series = series_in;
  double x0 = INFINITY, x1 = -INFINITY, y0 = INFINITY, y1 = -INFINITY;
  size_t points = 0;
  for (Series& s : series) {
    std::vector<double> x, y;
    for (size_t i = 0; i < s.x.size() && i < s.y.size(); ++i)
      if (std::isfinite(s.x[i]) && std::isfinite(s.y[i])) x.push_back(s.x[i]), y.push_back(s.y[i]);
    thin(x, y, size_t(2 * pw));
    s.x.swap(x);
    s.y.swap(y);
    for (size_t i = 0; i < s.x.size(); ++i) {
      x0 = std::min(x0, s.x[i]), x1 = std::max(x1, s.x[i]);
      y0 = std::min(y0, s.y[i]), y1 = std::max(y1, s.y[i]);
    }
    points += s.x.size();
  }
  std::ostringstream o;
  o << "<svg width=\"" << W << "\" height=\"" << H << "\" viewBox=\"0 0 " << W << ' ' << H
    << "\" font-family=\"sans-serif\" font-size=\"11\">";
  o << "<rect x=\"0.5\" y=\"0.5\" width=\"" << W - 1 << "\" height=\"" << H - 1 << "\" fill=\"#fff\" stroke=\"#ccc\"/>";
  o << "<text x=\"" << kPlotLeft << "\" y=\"20\" font-size=\"14\" font-weight=\"bold\" fill=\"#222\">" << html_escape(title) << "</text>";
  if (points == 0) {
    o << "<text x=\"" << W / 2 << "\" y=\"" << H / 2 << "\" text-anchor=\"middle\" fill=\"#888\">" << html_escape(empty_message) << "</text></svg>";
    return o.str();
  }
  if (x1 == x0) x0 -= 1, x1 += 1;
  if (y1 == y0) {
    const double pad = y0 == 0 ? 1 : std::fabs(y0) * 0.1;
    y0 -= pad, y1 += pad;
  } else {
    const double pad = (y1 - y0) * 0.05;
    y0 -= pad, y1 += pad;
  }
  auto sx = [&](double x) { return kPlotLeft + (x - x0) / (x1 - x0) * pw; };
  auto sy = [&](double y) { return kPlotTop + (y1 - y) / (y1 - y0) * ph; };
  char buf[64];
  // Grid, ticks and labels.
  const double ys = nice_step(y1 - y0, 5), xs = nice_step(x1 - x0, 6);
  for (double t = std::ceil(y0 / ys) * ys; t <= y1 + ys * 1e-9; t += ys) {
    const double v = std::fabs(t) < ys * 1e-9 ? 0 : t;
    std::snprintf(buf, sizeof buf, "%.1f", sy(v));
    o << "<line x1=\"" << kPlotLeft << "\" x2=\"" << kPlotLeft + pw << "\" y1=\"" << buf << "\" y2=\"" << buf << "\" stroke=\"#eee\"/>";
    o << "<text x=\"" << kPlotLeft - 6 << "\" y=\"" << buf << "\" dy=\"4\" text-anchor=\"end\" fill=\"#444\">" << fmt(v) << "</text>";
  }
  for (double t = std::ceil(x0 / xs) * xs; t <= x1 + xs * 1e-9; t += xs) {
    std::snprintf(buf, sizeof buf, "%.1f", sx(t));
    o << "<line x1=\"" << buf << "\" x2=\"" << buf << "\" y1=\"" << kPlotTop << "\" y2=\"" << kPlotTop + ph << "\" stroke=\"#eee\"/>";
    o << "<text x=\"" << buf << "\" y=\"" << kPlotTop + ph + 16 << "\" text-anchor=\"middle\" fill=\"#444\">" << fmt(t) << "</text>";
  }
  o << "<rect x=\"" << kPlotLeft << "\" y=\"" << kPlotTop << "\" width=\"" << pw << "\" height=\"" << ph << "\" fill=\"none\" stroke=\"#999\"/>";
  o << "<text x=\"" << kPlotLeft + pw / 2 << "\" y=\"" << H - 6 << "\" text-anchor=\"middle\" fill=\"#444\">" << html_escape(x_label) << "</text>";
  // Curves, clipped to the plot area.
  o << "<g>";
  for (const Series& s : series) {
    if (s.x.empty()) continue;
    o << "<polyline fill=\"none\" stroke=\"" << s.colour << "\" stroke-width=\"2\" stroke-opacity=\"" << s.opacity
      << "\" stroke-linejoin=\"round\" points=\"";
    for (size_t i = 0; i < s.x.size(); ++i) {
      std::snprintf(buf, sizeof buf, "%.1f,%.1f ", sx(s.x[i]), sy(s.y[i]));
      o << buf;
    }
    o << "\"/>";
    if (s.markers)
      for (size_t i = 0; i < s.x.size(); ++i) {
        std::snprintf(buf, sizeof buf, "cx=\"%.1f\" cy=\"%.1f\"", sx(s.x[i]), sy(s.y[i]));
        o << "<circle " << buf << " r=\"3\" fill=\"" << s.colour << "\"/>";
      }
  }
  o << "</g>";
  // Legend, top right.
  int lx = kPlotLeft + pw - 8;
  for (size_t k = series.size(); k-- > 0;) {
    const Series& s = series[k];
    if (s.label.empty()) continue;
    o << "<text x=\"" << lx << "\" y=\"20\" text-anchor=\"end\" fill=\"" << s.colour << "\">" << html_escape(s.label) << "</text>";
    lx -= int(7 * s.label.size()) + 16;
  }
  o << "</svg>";
  return o.str();
}

std::string report_html(const RunData& run) {
  // The series, from the metrics rows.
  std::vector<double> step, loss, lr, gnorm, sps, mfu, vstep, vloss, skipped_step, skipped_loss;
  std::vector<double> ema_x, ema_y;
  double ema = NAN;
  for (const json& m : run.metrics) {
    const double s = double(m["step"].get<int64_t>());
    auto put = [&](std::vector<double>& dst, const char* key) { dst.push_back(number(m, key).value_or(NAN)); };
    step.push_back(s);
    put(loss, "loss");
    put(lr, "lr");
    put(gnorm, "grad_norm");
    put(sps, "samples_per_s");
    put(mfu, "mfu");
    if (m.value("skipped", false)) skipped_step.push_back(s), skipped_loss.push_back(number(m, "loss").value_or(NAN));
    if (auto v = number(m, "val_loss")) vstep.push_back(s), vloss.push_back(*v);
    if (std::isfinite(loss.back())) {
      ema = std::isnan(ema) ? loss.back() : 0.9 * ema + 0.1 * loss.back();  // what a person reads off a noisy curve
      ema_x.push_back(s), ema_y.push_back(ema);
    }
  }
  // The training loss at the validation steps, for comparison in the validation chart.
  std::vector<double> vtrain;
  for (double s : vstep) {
    const auto it = std::lower_bound(step.begin(), step.end(), s);
    vtrain.push_back(it != step.end() ? loss[size_t(it - step.begin())] : NAN);
  }
  for (double& v : mfu) v *= 100;

  const std::string blue = kCurveColour, orange = "#ff7f0e", grey = "#7f7f7f", red = "#d62728";
  std::vector<std::string> charts;
  {
    std::vector<Series> s = {{"per step", blue, step, loss, false, 0.35}, {"EMA 0.9", blue, ema_x, ema_y, false, 1.0}};
    if (!skipped_step.empty()) s.push_back({"skipped (non-finite)", red, skipped_step, skipped_loss, true, 1.0});
    charts.push_back(svg_chart(kChartTitles[0], "step", s));
  }
  charts.push_back(svg_chart(kChartTitles[1], "step",
                             {{"validation", blue, vstep, vloss, true, 1.0}, {"training (same step)", grey, vstep, vtrain, false, 0.6}},
                             "no validation entries (train.val_every = 0?)"));
  charts.push_back(svg_chart(kChartTitles[2], "step", {{"", blue, step, lr, false, 1.0}}));
  {
    std::vector<Series> s = {{"", blue, step, gnorm, false, 1.0}};
    if (run.config && run.config->contains("train")) {
      const json& t = (*run.config)["train"];
      if (auto c = number(t, "clip_grad_norm"); c && *c > 0)
        s.push_back({"clip at " + fmt(*c), orange, {step.front(), step.back()}, {*c, *c}, false, 0.8});
    }
    charts.push_back(svg_chart(kChartTitles[3], "step", s));
  }
  charts.push_back(svg_chart(kChartTitles[4], "step", {{"", blue, step, sps, false, 1.0}}));
  charts.push_back(svg_chart(kChartTitles[5], "step", {{"", blue, step, mfu, false, 1.0}}));

  std::ostringstream o;
  // The folder's own name, also for "." or a path ending in '/'.
  const fs::path full = fs::weakly_canonical(fs::absolute(run.dir));
  const std::string name = full.filename().empty() ? full.parent_path().filename().string() : full.filename().string();
  const int chart_rows = (kChartCount + 1) / 2;
  o << "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>vigt-report: " << html_escape(name) << "</title>\n<style>\n"
    << "body{margin:0;background:#f6f6f6;color:#222;font-family:sans-serif;font-size:13px;width:" << kPageWidth << "px}\n"
    << "#header{position:absolute;left:0;top:0;width:" << kPageWidth << "px;height:" << kHeaderHeight - 8 << "px;overflow:hidden}\n"
    << "#header h1{margin:14px 24px 4px;font-size:22px}#header p{margin:0 24px;color:#555}\n"
    << "#charts{position:relative;height:" << kHeaderHeight + chart_rows * (kChartHeight + kChartGapY) << "px}\n"
    << ".chart{position:absolute;width:" << kChartWidth << "px;height:" << kChartHeight << "px}\n"
    << "section{margin:0 24px 24px;background:#fff;border:1px solid #ccc;padding:8px 16px}\n"
    << "h2{font-size:16px;margin:8px 0}table{border-collapse:collapse;margin:4px 0 12px}\n"
    << "td,th{border:1px solid #ddd;padding:3px 8px;text-align:right}th{background:#f0f0f0}td:first-child,th:first-child{text-align:left}\n"
    << "figure{display:inline-block;margin:6px;vertical-align:top;width:260px}figure img{width:256px;image-rendering:pixelated;border:1px solid #ccc;background:#000}\n"
    << "figcaption{font-size:11px;color:#444}pre{font-size:11px;max-height:480px;overflow:auto;background:#fafafa;border:1px solid #eee;padding:8px}\n"
    << ".warn{color:#a33}\n</style></head><body>\n";
  // Header: what run this is, in one line.
  o << "<div id=\"header\"><h1>" << html_escape(name) << "</h1><p>";
  const json& last = run.metrics.back();
  o << run.metrics.size() << " steps logged (" << last["step"].get<int64_t>() + 1 << " done)";
  if (auto v = number(last, "loss")) o << ", last loss " << fmt(*v);
  if (!vloss.empty()) o << ", best validation loss " << fmt(*std::min_element(vloss.begin(), vloss.end()));
  if (run.summary) {
    if (auto s = number(*run.summary, "seconds")) o << ", " << fmt(*s) << " s";
    if (run.summary->value("interrupted", false)) o << ", <b>interrupted</b>";
  } else {
    o << ", no summary.json yet";
  }
  o << "</p><p>" << html_escape(full.string()) << "</p></div>\n<div id=\"charts\">\n";
  for (int i = 0; i < kChartCount; ++i)
    o << "<div class=\"chart\" id=\"chart" << i << "\" style=\"left:" << chart_x(i) << "px;top:" << chart_y(i) << "px\">" << charts[size_t(i)]
      << "</div>\n";
  o << "</div>\n";

  // Renders next: what a person looks at first after the curves.
  if (!run.renders.empty()) {
    o << "<section><h2>Renders</h2>";
    std::string group;
    for (const Render& r : run.renders) {
      if (r.group != group) {
        group = r.group;
        o << "<h2>" << html_escape(group) << "</h2>";
      }
      o << "<figure><img alt=\"" << html_escape(r.name) << "\" src=\"data:image/png;base64," << base64(r.png) << "\"><figcaption><b>"
        << html_escape(r.name) << "</b> " << render_caption(r.name) << "</figcaption></figure>";
    }
    o << "</section>\n";
  }
  // Tables.
  o << "<section><h2>Run summary</h2>";
  if (run.summary && run.summary->is_object()) {
    o << "<table><tr><th>key</th><th>value</th></tr>";
    for (auto it = run.summary->begin(); it != run.summary->end(); ++it)
      if (!it->is_structured()) o << "<tr><td>" << html_escape(it.key()) << "</td><td>" << fmt_cell(*it) << "</td></tr>";
    o << "</table>";
  } else {
    o << "<p>no summary.json</p>";
  }
  {  // the last logged step, all its fields
    o << "<h2>Last step</h2><table><tr>";
    for (auto it = last.begin(); it != last.end(); ++it) o << "<th>" << html_escape(it.key()) << "</th>";
    o << "</tr><tr>";
    for (auto it = last.begin(); it != last.end(); ++it) o << "<td>" << fmt_cell(*it) << "</td>";
    o << "</tr></table>";
  }
  if (!vstep.empty()) {
    o << "<h2>Validation</h2><table><tr><th>step</th><th>validation loss</th><th>training loss</th></tr>";
    for (size_t i = 0; i < vstep.size(); ++i)
      o << "<tr><td>" << int64_t(vstep[i]) << "</td><td>" << fmt(vloss[i]) << "</td><td>" << (std::isfinite(vtrain[i]) ? fmt(vtrain[i]) : "&ndash;")
        << "</td></tr>";
    o << "</table>";
  }
  o << "</section>\n";

  if (run.eval && run.eval->is_object()) {
    // vigt-eval's tables: every metric that is {family: number}, one row each, families as columns
    // (the paper's Table 2 and Table 1 metrics first); any other object (settings) as key / value
    // pairs; arrays of objects (per_frame) as tables.
    const json& ev = *run.eval;
    auto is_metric = [](const json& v) {
      if (!v.is_object() || v.empty()) return false;
      for (auto f = v.begin(); f != v.end(); ++f)
        if (!f->is_number() && !f->is_null()) return false;
      return true;
    };
    std::vector<std::string> families, metrics;
    for (const char* first : {"absrel", "chamfer", "f1", "iou", "f1_nonground", "iou_nonground"})
      if (ev.contains(first) && is_metric(ev[first])) metrics.push_back(first);
    for (auto it = ev.begin(); it != ev.end(); ++it)
      if (is_metric(*it) && std::find(metrics.begin(), metrics.end(), it.key()) == metrics.end()) metrics.push_back(it.key());
    for (const auto& m : metrics)
      for (auto f = ev[m].begin(); f != ev[m].end(); ++f)
        if (f.key() != "overall" && std::find(families.begin(), families.end(), f.key()) == families.end()) families.push_back(f.key());
    families.push_back("overall");
    o << "<section><h2>Evaluation (vigt-eval)</h2><table><tr><th>metric</th>";
    for (const auto& f : families) o << "<th>" << html_escape(f) << "</th>";
    o << "</tr>";
    for (const auto& m : metrics) {
      o << "<tr><td>" << html_escape(m) << "</td>";
      for (const auto& f : families) o << "<td>" << (ev[m].contains(f) ? fmt_cell(ev[m][f]) : "&ndash;") << "</td>";
      o << "</tr>";
    }
    o << "</table>";
    for (auto it = ev.begin(); it != ev.end(); ++it) {
      if (it->is_object() && !is_metric(*it)) {
        o << "<h2>" << html_escape(it.key()) << "</h2><table><tr><th>key</th><th>value</th></tr>";
        for (auto k = it->begin(); k != it->end(); ++k) o << "<tr><td>" << html_escape(k.key()) << "</td><td>" << fmt_cell(*k) << "</td></tr>";
        o << "</table>";
      } else if (it->is_array() && !it->empty() && (*it)[0].is_object()) {
        const json& rows = *it;
        o << "<h2>" << html_escape(it.key()) << "</h2><table><tr>";
        for (auto k = rows[0].begin(); k != rows[0].end(); ++k) o << "<th>" << html_escape(k.key()) << "</th>";
        o << "</tr>";
        for (const json& r : rows) {
          o << "<tr>";
          for (auto k = rows[0].begin(); k != rows[0].end(); ++k) o << "<td>" << (r.contains(k.key()) ? fmt_cell(r[k.key()]) : "&ndash;") << "</td>";
          o << "</tr>";
        }
        o << "</table>";
      }
    }
    o << "</section>\n";
  }

  if (run.config) o << "<section><h2>Config</h2><pre>" << html_escape(run.config->dump(2)) << "</pre></section>\n";
  if (!run.warnings.empty()) {
    o << "<section><h2>Notes</h2><ul>";
    for (const auto& w : run.warnings) o << "<li class=\"warn\">" << html_escape(w) << "</li>";
    o << "</ul></section>\n";
  }
  o << "</body></html>\n";
  return o.str();
}

}  // namespace vigt::apps::report

// `stationctl study`: a type-1 gauge study on stationd or on result files, with its charts.
#include "daemon/cmd_study.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>

#include "calib/error.h"
#include "calib/input_file.h"
#include "daemon/cmd_online.h"
#include "daemon/control_socket.h"
#include "daemon/gauge_study.h"
#include "daemon/report.h"
#include "measure/error.h"
#include "measure/result.h"

namespace station::daemon {

namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using nlohmann::ordered_json;

// Common practice asks for at least this many repeats (VDA 5; AIAG MSA, the Cg/Cgk study).
constexpr int kRecommendedRepeats = 25;
constexpr int kMaxRepeats = 10000;
constexpr std::size_t kMaxResultsFileBytes = 64u << 20;  // a history of some 100 000 results
constexpr std::size_t kMaxValuesFileBytes = 16u << 20;
const char* const kFileForms =
    "give files written by 'stationctl measure --json > FILE' or 'stationctl history --json > "
    "FILE', or --values FILE with one diameter per line";

struct StudyArgs {
  std::string reference, tolerance;  // mm, as typed
  std::string repeats = "50";
  std::string percent = "20", sigmas = "6", limit = "1.33";
  std::string resolution = "0.001";
  std::vector<std::string> results;  // offline: result JSON files or directories
  std::string values;                // offline: one diameter per line
  std::string out_dir;
  std::string socket = default_control_socket();
  std::string part_id = "type1-study";
  bool allow_invalid = false;
  bool json = false;
};

// One repeat: a measurement of the reference part, valid or not, and where it came from.
struct Repeat {
  int number = 0;                    // 1, 2, ... in the study's order
  std::uint64_t measurement_id = 0;  // stationd's id; 0 for values and offline measurements
  bool valid = false;
  double diameter_mm = std::nan("");
  std::string decision;  // the result's decision against its own nominal; "" for --values
  std::string reason;    // why invalid
  std::string source;    // "stationd", "FILE", "FILE[3]", "FILE:7"
};

std::string fmt(const char* format, double v) {
  char s[64];
  std::snprintf(s, sizeof s, format, v);
  return s;
}

// ---- the repeats: from stationd, from result files, from a values file ---------------------

Repeat repeat_of(const measure::Result& r, std::string source) {
  Repeat rep;
  rep.measurement_id = r.measurement_id;
  rep.valid = r.valid() && std::isfinite(r.diameter_mm);
  rep.diameter_mm = r.diameter_mm;
  rep.decision = std::string(measure::to_string(r.decision));
  rep.reason = rep.valid ? "" : (r.reason.empty() ? "no valid diameter" : r.reason);
  rep.source = std::move(source);
  return rep;
}

// `repeats` measurements by stationd, exactly as `stationctl measure` asks for one, on one
// connection. Each result is taken from the reply to its own request, by its measurement id.
std::vector<Repeat> measure_on_stationd(const StudyArgs& a, int repeats) {
  std::optional<ControlClient> client;
  try {
    client.emplace(a.socket);
  } catch (const ControlError& e) {
    throw ControlError(std::string(e.what()) +
                       "; to study results from files instead, give --results FILE... or "
                       "--values FILE");
  }
  const json request = measure_request(a.part_id);
  std::vector<Repeat> out;
  std::uint64_t last_id = 0;
  for (int k = 1; k <= repeats; ++k) {
    const std::string which = "repeat " + std::to_string(k) + " of " + std::to_string(repeats);
    const std::string stopped = "; the study stopped after " + std::to_string(k - 1) +
                                " repeats: fix the cause and run it again";
    json reply;
    try {
      reply = client->request(request, kJobReplyTimeout);
    } catch (const ControlError& e) {
      throw ControlError(which + ": " + e.what() + stopped);
    }
    if (!reply.value("ok", false)) {
      throw ControlError(which + ": stationd refused the measurement: " +
                         reply.value("error", std::string("no reason given")) + stopped);
    }
    measure::Result r;
    try {
      r = reply.at("result").get<measure::Result>();
    } catch (const std::exception& e) {
      throw ControlError(which + ": stationd's reply holds no readable result (" + e.what() + ")" +
                         stopped);
    }
    // Each request is answered by a new measurement: a repeated or older id would count one
    // measurement twice.
    if (r.measurement_id <= last_id) {
      throw ControlError(which + ": stationd answered with measurement " +
                         std::to_string(r.measurement_id) + ", not after the previous " +
                         std::to_string(last_id) + stopped);
    }
    last_id = r.measurement_id;
    out.push_back(repeat_of(r, "stationd"));
  }
  return out;
}

// The results in one JSON file: one result object (measure --json), an array of them (history
// --json), or one object per line (measure --json >> FILE).
std::vector<Repeat> read_results_file(const std::string& path) {
  const std::string text = calib::read_file_limited(path, "results file", kMaxResultsFileBytes);
  if (const std::string kind = calib::binary_content_kind(text); !kind.empty()) {
    throw UsageError("results file '" + path + "' is not JSON (it looks like " + kind + "); " +
                     kFileForms);
  }
  std::vector<std::pair<json, std::string>> items;  // a result and where it is in the file
  try {
    const json j = json::parse(text);
    if (j.is_array()) {
      for (std::size_t i = 0; i < j.size(); ++i) {
        items.emplace_back(j[i], path + "[" + std::to_string(i) + "]");
      }
    } else {
      items.emplace_back(j, path);
    }
  } catch (const json::parse_error&) {  // not one document: one object per line
    std::istringstream lines(text);
    int number = 0;
    for (std::string line; std::getline(lines, line);) {
      ++number;
      if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
      try {
        items.emplace_back(json::parse(line), path + ":" + std::to_string(number));
      } catch (const json::parse_error& e) {
        throw UsageError("results file '" + path + "', line " + std::to_string(number) +
                         ": not JSON (" + e.what() + "); " + kFileForms);
      }
    }
  }
  if (items.empty()) {
    throw UsageError("results file '" + path + "' holds no results; " + kFileForms);
  }
  std::vector<Repeat> out;
  for (const auto& [item, where] : items) {
    try {
      out.push_back(repeat_of(item.get<measure::Result>(), where));
    } catch (const measure::MeasureError& e) {
      throw UsageError("results file " + where + ": " + e.what() + "; " + kFileForms);
    } catch (const json::exception& e) {
      throw UsageError("results file " + where + ": not a measurement result (" + e.what() + "); " +
                       kFileForms);
    }
  }
  return out;
}

// --results: files, and directories whose *.json files are read in name order. Results that all
// carry stationd's ids are put in id order; an id given twice is refused.
std::vector<Repeat> read_results(const std::vector<std::string>& given) {
  std::vector<Repeat> out;
  for (const std::string& path : given) {
    std::error_code ec;
    if (fs::is_directory(path, ec)) {
      std::vector<std::string> files;
      for (const auto& entry : fs::directory_iterator(path, ec)) {
        if (entry.path().extension() == ".json" && entry.is_regular_file(ec)) {
          files.push_back(entry.path().string());
        }
      }
      if (ec) {
        throw UsageError("--results '" + path + "': cannot list the directory: " + ec.message() +
                         "; check its permissions");
      }
      if (files.empty()) {
        throw UsageError("--results '" + path + "' is a directory without .json files; " +
                         kFileForms);
      }
      std::sort(files.begin(), files.end());
      for (const std::string& f : files) {
        for (Repeat& r : read_results_file(f)) out.push_back(std::move(r));
      }
    } else {
      for (Repeat& r : read_results_file(path)) out.push_back(std::move(r));
    }
  }
  const bool all_ids =
      std::all_of(out.begin(), out.end(), [](const Repeat& r) { return r.measurement_id > 0; });
  if (all_ids) {
    std::stable_sort(out.begin(), out.end(), [](const Repeat& x, const Repeat& y) {
      return x.measurement_id < y.measurement_id;
    });
  }
  std::map<std::uint64_t, const Repeat*> seen;
  for (const Repeat& r : out) {
    if (r.measurement_id == 0) continue;
    const auto [it, fresh] = seen.emplace(r.measurement_id, &r);
    if (!fresh) {
      throw UsageError("measurement " + std::to_string(r.measurement_id) + " is given twice, in " +
                       it->second->source + " and in " + r.source +
                       ": it would count twice; give each result once");
    }
  }
  return out;
}

// --values: one diameter (mm) per line; blank lines and lines starting with '#' are skipped.
std::vector<Repeat> read_values(const std::string& path) {
  const std::string text = calib::read_file_limited(path, "values file", kMaxValuesFileBytes);
  if (const std::string kind = calib::binary_content_kind(text); !kind.empty()) {
    throw UsageError("values file '" + path + "' is not text (it looks like " + kind +
                     "); give one diameter in millimetres per line");
  }
  std::vector<Repeat> out;
  std::istringstream lines(text);
  int number = 0;
  for (std::string line; std::getline(lines, line);) {
    ++number;
    const auto first = line.find_first_not_of(" \t\r");
    if (first == std::string::npos || line[first] == '#') continue;
    const auto last = line.find_last_not_of(" \t\r");
    const std::string field = line.substr(first, last - first + 1);
    char* end = nullptr;
    const double v = std::strtod(field.c_str(), &end);
    const std::string where = "values file '" + path + "', line " + std::to_string(number);
    if (end == field.c_str() || *end != '\0') {
      throw UsageError(where + ": '" + field +
                       "' is not a number of millimetres; give one diameter per line (blank "
                       "lines and lines starting with # are skipped)");
    }
    if (!std::isfinite(v) || !(v > 0.0)) {
      throw UsageError(where + ": '" + field + "' is not a positive finite diameter in mm");
    }
    Repeat r;
    r.valid = true;
    r.diameter_mm = v;
    r.source = path + ":" + std::to_string(number);
    out.push_back(std::move(r));
  }
  return out;
}

// ---- the charts ------------------------------------------------------------------------------

constexpr int kChartWidth = 960, kChartHeight = 600;
const cv::Scalar kWhite(255, 255, 255), kInk(0, 0, 0), kGrid(225, 225, 225);
const cv::Scalar kValueColour(60, 60, 60), kBarColour(200, 200, 200);
const cv::Scalar kReferenceColour(0, 150, 0), kLimitColour(0, 0, 220), kMeanColour(220, 90, 0);
constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;
constexpr double kTickScale = 0.5, kLabelScale = 0.6;

// Tick values at a step of 1, 2 or 5 times a power of ten, about `target` of them over [lo, hi],
// with the decimals the step needs.
struct Ticks {
  std::vector<double> values;
  int decimals = 0;
};
Ticks nice_ticks(double lo, double hi, int target, double min_step = 0.0) {
  const double raw = std::max((hi - lo) / target, 1e-12);
  const double magnitude = std::pow(10.0, std::floor(std::log10(raw)));
  const double f = raw / magnitude;
  double step = (f < 1.5 ? 1.0 : f < 3.0 ? 2.0 : f < 7.0 ? 5.0 : 10.0) * magnitude;
  step = std::max(step, min_step);
  Ticks t;
  t.decimals = std::max(0, static_cast<int>(std::ceil(-std::log10(step) - 1e-9)));
  for (double v = std::ceil(lo / step - 1e-9) * step; v <= hi + 1e-9 * step; v += step) {
    t.values.push_back(std::abs(v) < step * 1e-9 ? 0.0 : v);
  }
  return t;
}

// The plot area of a chart and its data ranges.
struct Plot {
  cv::Rect area{100, 60, 640, 460};
  double x0 = 0, x1 = 1, y0 = 0, y1 = 1;
  int px(double x) const { return area.x + cvRound((x - x0) / (x1 - x0) * area.width); }
  int py(double y) const {
    return area.y + area.height - cvRound((y - y0) / (y1 - y0) * area.height);
  }
};

void text_at(cv::Mat& img, const std::string& s, cv::Point origin, double scale,
             const cv::Scalar& colour = kInk) {
  cv::putText(img, s, origin, kFont, scale, colour, 1, cv::LINE_AA);
}

cv::Size text_size(const std::string& s, double scale) {
  int baseline = 0;
  return cv::getTextSize(s, kFont, scale, 1, &baseline);
}

void dashed_line(cv::Mat& img, cv::Point a, cv::Point b, const cv::Scalar& colour) {
  const double length = std::hypot(b.x - a.x, b.y - a.y);
  constexpr double kOn = 10, kOff = 6;
  for (double s = 0; s < length; s += kOn + kOff) {
    const double e = std::min(s + kOn, length);
    const auto at = [&](double d) {
      return cv::Point(cvRound(a.x + (b.x - a.x) * d / length),
                       cvRound(a.y + (b.y - a.y) * d / length));
    };
    cv::line(img, at(s), at(e), colour, 2, cv::LINE_AA);
  }
}

// Frame, grid, tick values and axis labels; the y label reads upwards.
void draw_axes(cv::Mat& img, const Plot& p, const Ticks& xt, const Ticks& yt,
               const std::string& x_label, const std::string& y_label, const std::string& title) {
  for (const double x : xt.values) {
    const int X = p.px(x);
    cv::line(img, {X, p.area.y}, {X, p.area.y + p.area.height}, kGrid, 1);
    cv::line(img, {X, p.area.y + p.area.height}, {X, p.area.y + p.area.height + 6}, kInk, 1);
    const std::string s = fmt(("%." + std::to_string(xt.decimals) + "f").c_str(), x);
    const cv::Size size = text_size(s, kTickScale);
    text_at(img, s, {X - size.width / 2, p.area.y + p.area.height + 12 + size.height}, kTickScale);
  }
  int widest = 0;
  for (const double y : yt.values) {
    const int Y = p.py(y);
    cv::line(img, {p.area.x, Y}, {p.area.x + p.area.width, Y}, kGrid, 1);
    cv::line(img, {p.area.x - 6, Y}, {p.area.x, Y}, kInk, 1);
    const std::string s = fmt(("%." + std::to_string(yt.decimals) + "f").c_str(), y);
    const cv::Size size = text_size(s, kTickScale);
    widest = std::max(widest, size.width);
    text_at(img, s, {p.area.x - 10 - size.width, Y + size.height / 2}, kTickScale);
  }
  cv::rectangle(img, p.area, kInk, 1);

  const cv::Size xs = text_size(x_label, kLabelScale);
  text_at(img, x_label, {p.area.x + (p.area.width - xs.width) / 2, kChartHeight - 18}, kLabelScale);
  const cv::Size ys = text_size(y_label, kLabelScale);
  cv::Mat label(ys.height + 10, ys.width + 4, CV_8UC3, kWhite);
  text_at(label, y_label, {2, ys.height + 3}, kLabelScale);
  cv::Mat upwards;
  cv::rotate(label, upwards, cv::ROTATE_90_COUNTERCLOCKWISE);
  const int lx = std::max(2, p.area.x - 16 - widest - upwards.cols);
  const int ly = p.area.y + (p.area.height - upwards.rows) / 2;
  if (ly >= 0 && ly + upwards.rows <= img.rows) {
    upwards.copyTo(img(cv::Rect(lx, ly, upwards.cols, upwards.rows)));
  }
  const cv::Size ts = text_size(title, kLabelScale);
  text_at(img, title, {(kChartWidth - ts.width) / 2, 32}, kLabelScale);
}

// The legend beside the plot: a sample of each line and its meaning.
struct LegendEntry {
  std::string text;
  cv::Scalar colour;
  bool dashed = false;
  bool dot = false;
};
void draw_legend(cv::Mat& img, const Plot& p, const std::vector<LegendEntry>& entries) {
  const int x = p.area.x + p.area.width + 16;
  int y = p.area.y + 14;
  for (const LegendEntry& e : entries) {
    if (e.dot) {
      cv::circle(img, {x + 14, y - 4}, 4, e.colour, cv::FILLED, cv::LINE_AA);
    } else if (e.dashed) {
      dashed_line(img, {x, y - 4}, {x + 28, y - 4}, e.colour);
    } else {
      cv::line(img, {x, y - 4}, {x + 28, y - 4}, e.colour, 2, cv::LINE_AA);
    }
    text_at(img, e.text, {x + 36, y}, 0.45);
    y += 24;
  }
}

std::string verdict_text(const GaugeStudy& g) { return g.pass ? "capable" : "not capable"; }

std::string chart_title(const char* what, const GaugeStudy& g) {
  return std::string(what) + ": n " + std::to_string(g.n) + ", Cg " + fmt("%.2f", g.cg) + ", Cgk " +
         fmt("%.2f", g.cgk) + " (" + verdict_text(g) + ")";
}

std::vector<LegendEntry> legend(const GaugeStudyOptions& o, const GaugeStudy& g, bool values) {
  std::vector<LegendEntry> entries;
  if (values) entries.push_back({"values", kValueColour, false, true});
  entries.push_back({"reference " + fmt("%.4f", o.reference_mm), kReferenceColour});
  entries.push_back({"ref +- " + fmt("%g", o.percent / 200.0) + " T", kLimitColour, true});
  entries.push_back({"mean " + fmt("%.4f", g.mean_mm), kMeanColour});
  return entries;
}

// The limits x_m +- percent/200 T (dashed), the reference and the mean across the plot:
// horizontal lines at those diameters, or vertical ones where diameters run along x.
void draw_reference_lines(cv::Mat& img, const Plot& p, const GaugeStudyOptions& o,
                          const GaugeStudy& g, bool vertical) {
  const double half_band = o.percent / 200.0 * o.tolerance_mm;
  const auto line = [&](double d, const cv::Scalar& colour, bool dashed) {
    const cv::Point a = vertical ? cv::Point(p.px(d), p.area.y) : cv::Point(p.area.x, p.py(d));
    const cv::Point b = vertical ? cv::Point(p.px(d), p.area.y + p.area.height)
                                 : cv::Point(p.area.x + p.area.width, p.py(d));
    if (dashed) {
      dashed_line(img, a, b, colour);
    } else {
      cv::line(img, a, b, colour, 2, cv::LINE_AA);
    }
  };
  line(o.reference_mm - half_band, kLimitColour, true);
  line(o.reference_mm + half_band, kLimitColour, true);
  line(o.reference_mm, kReferenceColour, false);
  line(g.mean_mm, kMeanColour, false);
}

// Each value against its repeat number, with the reference, the reference +- percent/200 T
// limits that Cgk is judged against, and the mean.
cv::Mat draw_run_chart(const std::vector<double>& v, const GaugeStudyOptions& o,
                       const GaugeStudy& g) {
  cv::Mat img(kChartHeight, kChartWidth, CV_8UC3, kWhite);
  const double half_band = o.percent / 200.0 * o.tolerance_mm;
  double lo = std::min({g.min_mm, o.reference_mm - half_band, g.mean_mm});
  double hi = std::max({g.max_mm, o.reference_mm + half_band, g.mean_mm});
  const double pad = 0.08 * (hi - lo);
  Plot p;
  p.y0 = lo - pad;
  p.y1 = hi + pad;
  p.x0 = 0.5;
  p.x1 = v.size() + 0.5;
  draw_axes(img, p, nice_ticks(1, static_cast<double>(v.size()), 10, 1.0),
            nice_ticks(p.y0, p.y1, 8), "repeat", "diameter (mm)",
            chart_title("Type-1 study, run chart", g));
  draw_reference_lines(img, p, o, g, false);
  std::vector<cv::Point> points;
  for (std::size_t i = 0; i < v.size(); ++i) points.emplace_back(p.px(i + 1.0), p.py(v[i]));
  cv::polylines(img, points, false, kBarColour, 1, cv::LINE_AA);
  for (const cv::Point& q : points) cv::circle(img, q, 4, kValueColour, cv::FILLED, cv::LINE_AA);
  draw_legend(img, p, legend(o, g, true));
  return img;
}

// The values' histogram (about sqrt(n) classes over their range), with the reference, the
// limits and the mean as vertical lines.
cv::Mat draw_histogram(const std::vector<double>& v, const GaugeStudyOptions& o,
                       const GaugeStudy& g) {
  cv::Mat img(kChartHeight, kChartWidth, CV_8UC3, kWhite);
  const double half_band = o.percent / 200.0 * o.tolerance_mm;
  const int classes =
      std::clamp(static_cast<int>(std::ceil(std::sqrt(static_cast<double>(v.size())))), 5, 25);
  double first = g.min_mm, width = (g.max_mm - g.min_mm) / classes;
  if (!(width > 0)) {  // no scatter: one class a resolution step wide
    width = o.resolution_mm;
    first = g.min_mm - width * classes / 2.0;
  }
  std::vector<int> counts(static_cast<std::size_t>(classes), 0);
  for (const double x : v) {
    const int k = std::clamp(static_cast<int>((x - first) / width), 0, classes - 1);
    ++counts[static_cast<std::size_t>(k)];
  }
  const double lo = std::min(first, o.reference_mm - half_band);
  const double hi = std::max(first + width * classes, o.reference_mm + half_band);
  const double pad = 0.06 * (hi - lo);
  Plot p;
  p.x0 = lo - pad;
  p.x1 = hi + pad;
  p.y0 = 0;
  p.y1 = std::max(1, *std::max_element(counts.begin(), counts.end())) * 1.1;
  draw_axes(img, p, nice_ticks(p.x0, p.x1, 5), nice_ticks(0, p.y1, 8, 1.0), "diameter (mm)",
            "repeats", chart_title("Type-1 study, histogram", g));
  for (int k = 0; k < classes; ++k) {
    const int c = counts[static_cast<std::size_t>(k)];
    if (c == 0) continue;
    const cv::Point a(p.px(first + k * width), p.py(c)), b(p.px(first + (k + 1) * width), p.py(0));
    cv::rectangle(img, a, b, kBarColour, cv::FILLED);
    cv::rectangle(img, a, b, kValueColour, 1);
  }
  draw_reference_lines(img, p, o, g, true);
  draw_legend(img, p, legend(o, g, false));
  return img;
}

// ---- the report --------------------------------------------------------------------------------

std::string pass_text(bool pass) { return pass ? "pass" : "FAIL"; }

// "(0.2 T) / (6 s)" and "(0.1 T - |bias|) / (3 s)" for the options in use.
std::string cg_formula(const GaugeStudyOptions& o) {
  return "(" + fmt("%g", o.percent / 100.0) + " T) / (" + fmt("%g", o.sigmas) + " s)";
}
std::string cgk_formula(const GaugeStudyOptions& o) {
  return "(" + fmt("%g", o.percent / 200.0) + " T - |bias|) / (" + fmt("%g", o.sigmas / 2.0) +
         " s)";
}

std::string describe_repeat(const Repeat& r) {
  std::string s = "repeat " + std::to_string(r.number);
  if (r.measurement_id > 0) s += " (measurement " + std::to_string(r.measurement_id) + ")";
  if (r.source != "stationd") s += " in " + r.source;
  return s;
}

// " repeat 3 (measurement 14): reason; repeat 9 ...", for stderr.
std::string invalid_list(const std::vector<Repeat>& repeats) {
  std::string s;
  for (const Repeat& r : repeats) {
    if (!r.valid) s += (s.empty() ? " " : "; ") + describe_repeat(r) + ": " + r.reason;
  }
  return s;
}

struct Report {
  GaugeStudyOptions options;
  GaugeStudy study;
  std::vector<Repeat> repeats;
  std::string origin;  // "stationd" or "files"
  std::vector<std::string> charts;
  std::vector<std::string> warnings;
};

void print_text(const Report& r, std::ostream& out) {
  const GaugeStudy& g = r.study;
  const GaugeStudyOptions& o = r.options;
  char line[512];
  const int total = static_cast<int>(r.repeats.size());
  out << "study        type 1, " << total << " repeats "
      << (r.origin == "stationd" ? std::string("measured by stationd") : "from files") << "\n";
  std::snprintf(line, sizeof line, "reference    %.5f mm, tolerance T %.5f mm\n", o.reference_mm,
                o.tolerance_mm);
  out << line;
  out << "n            " << g.n << " valid of " << total << "\n";
  std::snprintf(line, sizeof line, "mean         %.5f mm (min %.5f, max %.5f)\n", g.mean_mm,
                g.min_mm, g.max_mm);
  out << line;
  std::snprintf(line, sizeof line, "s            %.5f mm (standard error of the mean %.5f mm)\n",
                g.s_mm, g.se_mm);
  out << line;
  std::snprintf(line, sizeof line, "bias         %+.5f mm, t %.3f, p %.3g: %s (alpha %g)\n",
                g.bias_mm, g.t, g.p, g.bias_significant ? "significant" : "not significant",
                o.alpha);
  out << line;
  out << "Cg           " << fmt("%.3f", g.cg) << " = " << cg_formula(o) << ", limit "
      << fmt("%g", o.limit) << ": " << pass_text(g.cg_pass) << "\n";
  out << "Cgk          " << fmt("%.3f", g.cgk) << " = " << cgk_formula(o) << ", limit "
      << fmt("%g", o.limit) << ": " << pass_text(g.cgk_pass) << "\n";
  std::snprintf(line, sizeof line, "resolution   %g mm = %.2f %% of T, limit %g %%: %s\n",
                o.resolution_mm, g.resolution_percent, o.max_resolution_percent,
                pass_text(g.resolution_pass).c_str());
  out << line;
  int invalid = 0;
  for (const Repeat& rep : r.repeats) {
    if (rep.valid) continue;
    out << (invalid++ == 0 ? "invalid      " : "             ") << describe_repeat(rep) << ": "
        << rep.reason << "\n";
  }
  if (invalid == 0) out << "invalid      none\n";
  out << "result       " << verdict_text(g) << " ("
      << (g.pass ? std::string("Cg, Cgk and resolution pass")
                 : std::string("Cg ") + pass_text(g.cg_pass) + ", Cgk " + pass_text(g.cgk_pass) +
                       ", resolution " + pass_text(g.resolution_pass))
      << ")\n";
  for (const std::string& c : r.charts) out << "chart        " << c << "\n";
}

ordered_json report_json(const Report& r) {
  const GaugeStudy& g = r.study;
  const GaugeStudyOptions& o = r.options;
  ordered_json repeats = ordered_json::array();
  ordered_json invalid = ordered_json::array();
  for (const Repeat& rep : r.repeats) {
    ordered_json j = {{"repeat", rep.number},
                      {"measurement_id", rep.measurement_id},
                      {"valid", rep.valid},
                      {"diameter_mm", json_number(rep.valid ? rep.diameter_mm : std::nan(""))},
                      {"decision", rep.decision},
                      {"reason", rep.reason},
                      {"source", rep.source}};
    if (!rep.valid) invalid.push_back(j);
    repeats.push_back(std::move(j));
  }
  ordered_json charts = nullptr;
  if (r.charts.size() == 2) charts = {{"run_chart", r.charts[0]}, {"histogram", r.charts[1]}};
  return {{"study", "type-1"},
          {"origin", r.origin},
          {"reference_mm", o.reference_mm},
          {"tolerance_mm", o.tolerance_mm},
          {"percent", o.percent},
          {"sigmas", o.sigmas},
          {"limit", o.limit},
          {"alpha", o.alpha},
          {"resolution_mm", o.resolution_mm},
          {"max_resolution_percent", o.max_resolution_percent},
          {"repeats_total", r.repeats.size()},
          {"n", g.n},
          {"n_invalid", invalid.size()},
          {"mean_mm", g.mean_mm},
          {"s_mm", g.s_mm},
          {"se_mm", g.se_mm},
          {"min_mm", g.min_mm},
          {"max_mm", g.max_mm},
          {"bias_mm", g.bias_mm},
          {"t", json_number(g.t)},
          {"p", g.p},
          {"bias_significant", g.bias_significant},
          {"cg", json_number(g.cg)},
          {"cgk", json_number(g.cgk)},
          {"cg_pass", g.cg_pass},
          {"cgk_pass", g.cgk_pass},
          {"resolution_percent", g.resolution_percent},
          {"resolution_pass", g.resolution_pass},
          {"pass", g.pass},
          {"invalid", invalid},
          {"repeats", repeats},
          {"charts", charts},
          {"warnings", r.warnings}};
}

// ---- the command -------------------------------------------------------------------------------

GaugeStudyOptions parse_options(const StudyArgs& a, const CLI::App& app) {
  if (app.count("--reference") == 0) {
    throw UsageError(
        "--reference MM is required: the reference part's known diameter, e.g. "
        "--reference 101.417");
  }
  if (app.count("--tolerance") == 0) {
    throw UsageError(
        "--tolerance MM is required: the feature's whole tolerance T (upper minus "
        "lower limit), e.g. --tolerance 0.2");
  }
  GaugeStudyOptions o;
  o.reference_mm =
      parse_number("--reference", a.reference, "millimetres", NumberRange::kPositive, "101.417");
  o.tolerance_mm =
      parse_number("--tolerance", a.tolerance, "millimetres", NumberRange::kPositive, "0.2");
  o.percent = parse_number("--percent", a.percent, "percent of T", NumberRange::kPositive, "20");
  if (o.percent > 100.0) {
    throw UsageError("--percent '" + a.percent +
                     "' is more than 100; give the share of T the gauge's spread may take, "
                     "e.g. --percent 20 (VDA 5) or 15");
  }
  o.sigmas = parse_number("--sigmas", a.sigmas, "standard deviations", NumberRange::kPositive, "6");
  o.limit =
      parse_number("--limit", a.limit, "(a capability index)", NumberRange::kPositive, "1.33");
  o.resolution_mm =
      parse_number("--resolution", a.resolution, "millimetres", NumberRange::kPositive, "0.001");
  return o;
}

int run_study(const StudyArgs& a, const CLI::App& app, std::ostream& out, std::ostream& err) {
  // Every option is checked before the first measurement: a study takes minutes.
  const GaugeStudyOptions options = parse_options(a, app);
  const bool offline = !a.results.empty() || !a.values.empty();
  int repeats = 0;
  if (offline) {
    for (const char* name : {"--repeats", "--part", "--socket"}) {
      if (app.count(name) > 0) {
        throw UsageError(std::string(name) +
                         " belongs to the study on stationd: with --results or --values the "
                         "study takes every result in the files");
      }
    }
  } else {
    repeats = static_cast<int>(parse_count("--repeats", a.repeats, 2, kMaxRepeats));
  }

  std::vector<FileUse> inputs;
  for (const std::string& r : a.results) inputs.push_back({"--results", r, r});
  if (!a.values.empty()) inputs.push_back({"--values", a.values, a.values});
  std::vector<std::string> chart_paths;
  if (!a.out_dir.empty()) {
    std::error_code ec;
    if (fs::exists(a.out_dir, ec) && !fs::is_directory(a.out_dir, ec)) {
      throw UsageError("--out '" + a.out_dir +
                       "' is a file, not a directory; give a directory for run_chart.png and "
                       "histogram.png (it is created if missing)");
    }
    std::vector<FileUse> outputs;
    for (const char* name : {"run_chart.png", "histogram.png"}) {
      chart_paths.push_back((fs::path(a.out_dir) / name).string());
      outputs.push_back({"--out", a.out_dir, chart_paths.back()});
    }
    check_outputs(inputs, outputs);
  }

  Report report;
  report.options = options;
  if (offline) {
    report.origin = "files";
    report.repeats = a.values.empty() ? read_results(a.results) : read_values(a.values);
  } else {
    report.origin = "stationd";
    report.repeats = measure_on_stationd(a, repeats);
  }
  std::vector<double> values;
  for (std::size_t i = 0; i < report.repeats.size(); ++i) {
    Repeat& r = report.repeats[i];
    r.number = static_cast<int>(i) + 1;
    if (r.valid) values.push_back(r.diameter_mm);
  }
  const std::size_t invalid = report.repeats.size() - values.size();
  const std::string input = offline ? "the files" : "stationd's measurements";
  if (values.size() < 2) {
    const std::string few = input + " gave " + std::to_string(values.size()) + " valid result" +
                            (values.size() == 1 ? "" : "s") + " of " +
                            std::to_string(report.repeats.size()) +
                            "; a study needs at least 2 (25 or more are recommended)";
    if (invalid == 0) throw UsageError(few + "; give more results");
    err << "stationctl: " << few << "; without a valid result:" << invalid_list(report.repeats)
        << "\n";
    return kExitInvalidMeasurement;
  }
  report.study = compute_gauge_study(values, options);
  if (report.study.s_mm == 0.0) {
    throw UsageError("all " + std::to_string(values.size()) + " valid values from " + input +
                     " are " + fmt("%.6f", values.front()) +
                     " mm: without scatter Cg and Cgk say nothing; give results of a finer "
                     "resolution (stationctl measure --json keeps every digit)");
  }
  if (values.size() < static_cast<std::size_t>(kRecommendedRepeats)) {
    report.warnings.push_back("only " + std::to_string(values.size()) +
                              " valid repeats: VDA 5 and AIAG MSA ask for at least " +
                              std::to_string(kRecommendedRepeats) +
                              " (50 is usual), so s and the indices are uncertain");
  }
  if (invalid > 0) {
    report.warnings.push_back(
        std::to_string(invalid) + " of " + std::to_string(report.repeats.size()) +
        " repeats had no valid result and are left out of the figures" +
        (a.allow_invalid ? " (--allow-invalid)"
                         : "; the study counts as failed (give --allow-invalid to accept that)"));
  }

  // The charts are a side output: if they cannot be written, the figures still stand.
  std::string chart_error;
  if (!chart_paths.empty()) {
    try {
      write_png(chart_paths[0], draw_run_chart(values, options, report.study), "run chart");
      write_png(chart_paths[1], draw_histogram(values, options, report.study), "histogram");
      report.charts = chart_paths;
    } catch (const calib::CalibError& e) {
      chart_error = e.what();
    }
  }

  if (a.json) {
    out << report_json(report).dump() << "\n";
  } else {
    print_text(report, out);
  }
  out.flush();
  for (const std::string& w : report.warnings) err << "stationctl: warning: " << w << "\n";
  if (!chart_error.empty()) {
    err << "stationctl: warning: --out '" << a.out_dir << "': " << chart_error
        << "; the figures above are complete, only the charts are missing\n";
  }
  if (invalid > 0 && !a.allow_invalid) {
    err << "stationctl: " << invalid << " repeat" << (invalid == 1 ? "" : "s")
        << " without a valid result:" << invalid_list(report.repeats)
        << "; the study is not valid (--allow-invalid leaves them out)\n";
    return kExitInvalidMeasurement;
  }
  if (!report.study.pass) {
    err << "stationctl: the gauge is not capable for T " << fmt("%g", options.tolerance_mm)
        << " mm: Cg " << fmt("%.3f", report.study.cg) << ", Cgk " << fmt("%.3f", report.study.cgk)
        << " (limit " << fmt("%g", options.limit) << "), resolution "
        << fmt("%.2f", report.study.resolution_percent) << " % of T (limit "
        << fmt("%g", options.max_resolution_percent) << " %)\n";
    return kExitStudyFailed;
  }
  return chart_error.empty() ? kExitOk : kExitSideOutput;
}

}  // namespace

Command add_study_command(CLI::App& parent) {
  auto args = std::make_shared<StudyArgs>();
  CLI::App* app = parent.add_subcommand(
      "study",
      "Type-1 gauge study: measure one reference part --repeats times on stationd (or read "
      "results from files) and judge Cg, Cgk, the bias and the resolution against --tolerance");
  app->footer(
      "Formulas (VDA Volume 5; Bosch booklet 10, Capability of measurement processes), with\n"
      "x_m the reference, T the tolerance, mean and s of the n valid repeats:\n"
      "  Cg  = (P/100 T) / (K s)                  default (0.2 T) / (6 s), pass >= --limit 1.33\n"
      "  Cgk = (P/200 T - |mean - x_m|) / (K/2 s) default (0.1 T - |bias|) / (3 s)\n"
      "  bias = mean - x_m, t = |bias| / (s / sqrt(n)), two-sided p (Student, n - 1), significant\n"
      "  below 0.05; resolution <= 5 % of T. P is --percent, K is --sigmas.\n"
      "Online (default) it sends stationd n measure requests, as 'stationctl measure' does;\n"
      "offline --results reads result JSON (measure --json, history --json, one object per\n"
      "line; a directory: its *.json files), --values one diameter in mm per line.\n"
      "--out DIR writes run_chart.png and histogram.png.\n"
      "Exit status: 0 capable, 5 not capable (Cg, Cgk or resolution fail), 3 a repeat without\n"
      "a valid result (unless --allow-invalid), 4 capable but the charts not written, 2 bad\n"
      "options or files, 1 unexpected failure, or stationd refused or is not running.");
  app->add_option("--reference", args->reference, "the reference part's known diameter x_m, mm")
      ->type_name("MM");
  app->add_option("--tolerance", args->tolerance,
                  "the feature's whole tolerance T (upper minus lower limit), mm")
      ->type_name("MM");
  app->add_option("--repeats", args->repeats,
                  "measurements on stationd (at least 2; 25 or more recommended)")
      ->capture_default_str()
      ->type_name("N");
  app->add_option("--percent", args->percent, "share of T the gauge's spread may take, percent")
      ->capture_default_str()
      ->type_name("P");
  app->add_option("--sigmas", args->sigmas, "standard deviations the spread counts")
      ->capture_default_str()
      ->type_name("K");
  app->add_option("--limit", args->limit, "Cg and Cgk pass at or above this")
      ->capture_default_str()
      ->type_name("C");
  app->add_option("--resolution", args->resolution,
                  "the result's resolution, mm (the PLC's registers: 1 um), at most 5 % of T")
      ->capture_default_str()
      ->type_name("MM");
  auto* results =
      app->add_option("--results", args->results,
                      "offline: result JSON files (stationctl measure --json, history --json) or "
                      "directories of them")
          ->expected(1, CLI::detail::expected_max_vector_size)
          ->type_name("FILE|DIR");
  app->add_option("--values", args->values, "offline: one diameter in mm per line")
      ->type_name("FILE")
      ->excludes(results);
  app->add_option("--out", args->out_dir, "write run_chart.png and histogram.png here")
      ->type_name("DIR");
  app->add_flag("--allow-invalid", args->allow_invalid,
                "leave repeats without a valid result out (they are reported) instead of "
                "failing the study");
  app->add_flag("--json", args->json, "print the study as one JSON object");
  app->add_option("--socket", args->socket, "stationd's control socket")
      ->capture_default_str()
      ->type_name("PATH");
  app->add_option("--part", args->part_id, "the part id stored with each measurement")
      ->capture_default_str()
      ->type_name("ID");
  CLI::App* app_ref = app;
  return {app, [args, app_ref](std::ostream& out, std::ostream& err) {
            return run_study(*args, *app_ref, out, err);
          }};
}

}  // namespace station::daemon

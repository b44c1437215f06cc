// The mission report: readers (PLY, summary.json, the MCAP files), the
// figures (OpenCV) and the HTML. See report.hpp.
#include "tools/report/report.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <bit>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <numbers>
#include <sstream>

#include "modules/state_estimator/state_estimator.hpp"
#include "platform/core/atomic_file.hpp"
#include "modules/velocity_limits/detection_confidence.hpp"
#include "platform/record/recording.hpp"
#include "tools/eval/eval.hpp"

namespace rivermap::report {

namespace {

// ---- small helpers ----

constexpr double kNsPerS = 1e9;
constexpr double kNsPerMs = 1e6;
constexpr double kPercent = 100.0;

std::string format(const char* fmt, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, fmt, v);
  return buf;
}

std::string html_escape(std::string_view s) {
  std::string out;
  out.reserve(s.size());
  for (const char c : s) {
    switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      case '\'': out += "&#39;"; break;
      default: out += c;
    }
  }
  return out;
}

bool is_regular_file(const std::string& path) {
  struct stat st {};
  return ::stat(path.c_str(), &st) == 0 && S_ISREG(st.st_mode);
}

bool is_directory(const std::string& path) {
  struct stat st {};
  return ::stat(path.c_str(), &st) == 0 && S_ISDIR(st.st_mode);
}

Result<std::string> read_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return Status(ErrorCode::kNotFound, path + ": cannot open");
  std::ostringstream s;
  s << f.rdbuf();
  if (f.bad()) return Status(ErrorCode::kIo, path + ": read error");
  return s.str();
}

Status make_dirs(const std::string& dir) {
  for (std::size_t pos = 1; pos <= dir.size(); ++pos) {
    if (pos == dir.size() || dir[pos] == '/') {
      const std::string part = dir.substr(0, pos);
      if (::mkdir(part.c_str(), 0755) != 0 && errno != EEXIST) {
        return Status(ErrorCode::kIo, "cannot create directory " + part + ": " + std::strerror(errno));
      }
    }
  }
  if (!is_directory(dir)) return Status(ErrorCode::kIo, "cannot create directory " + dir + ": not a directory");
  return Status::ok();
}

}  // namespace


// ---- JSON (just enough for summary.json) ----

namespace {

// Nesting deeper than this is not a run summary.
constexpr int kMaxJsonDepth = 32;
constexpr int kHexDigits = 4;

struct Json {
  enum class Kind { kNull, kBool, kNumber, kString, kArray, kObject };
  Kind kind = Kind::kNull;
  std::string text;  // string value, or the number's text
  bool boolean = false;
  std::vector<Json> items;
  std::vector<std::pair<std::string, Json>> members;
  const Json* find(std::string_view key) const {
    for (const auto& [k, v] : members) {
      if (k == key) return &v;
    }
    return nullptr;
  }
};

class JsonParser {
 public:
  explicit JsonParser(std::string_view s) : s_(s) {}
  bool parse(Json& out) {
    if (!value(out, 0)) return false;
    ws();
    return i_ == s_.size();
  }

 private:
  void ws() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\n' || s_[i_] == '\r' || s_[i_] == '\t')) ++i_;
  }
  bool eat(char c) {
    ws();
    if (i_ < s_.size() && s_[i_] == c) {
      ++i_;
      return true;
    }
    return false;
  }
  bool literal(std::string_view w) {
    if (s_.substr(i_, w.size()) != w) return false;
    i_ += w.size();
    return true;
  }
  static void utf8(std::uint32_t cp, std::string& out) {
    if (cp < 0x80) {
      out += static_cast<char>(cp);
    } else if (cp < 0x800) {
      out += static_cast<char>(0xC0 | (cp >> 6));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    } else {
      out += static_cast<char>(0xE0 | (cp >> 12));
      out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    }
  }
  bool string(std::string& out) {
    if (!eat('"')) return false;
    while (i_ < s_.size()) {
      const char c = s_[i_++];
      if (c == '"') return true;
      if (c != '\\') {
        out += c;
        continue;
      }
      if (i_ >= s_.size()) return false;
      const char e = s_[i_++];
      switch (e) {
        case '"': case '\\': case '/': out += e; break;
        case 'b': out += '\b'; break;
        case 'f': out += '\f'; break;
        case 'n': out += '\n'; break;
        case 'r': out += '\r'; break;
        case 't': out += '\t'; break;
        case 'u': {
          if (i_ + kHexDigits > s_.size()) return false;
          std::uint32_t cp = 0;
          for (int k = 0; k < kHexDigits; ++k) {
            const char h = s_[i_++];
            cp <<= 4;
            if (h >= '0' && h <= '9') cp |= static_cast<std::uint32_t>(h - '0');
            else if (h >= 'a' && h <= 'f') cp |= static_cast<std::uint32_t>(h - 'a' + 10);
            else if (h >= 'A' && h <= 'F') cp |= static_cast<std::uint32_t>(h - 'A' + 10);
            else return false;
          }
          utf8(cp, out);  // a surrogate half stays a (harmless) 3-byte sequence
          break;
        }
        default: return false;
      }
    }
    return false;
  }
  bool value(Json& v, int depth) {
    if (depth > kMaxJsonDepth) return false;
    ws();
    if (i_ >= s_.size()) return false;
    const char c = s_[i_];
    if (c == '{') {
      ++i_;
      v.kind = Json::Kind::kObject;
      if (eat('}')) return true;
      do {
        std::string key;
        Json member;
        if (!string(key) || !eat(':') || !value(member, depth + 1)) return false;
        v.members.emplace_back(std::move(key), std::move(member));
      } while (eat(','));
      return eat('}');
    }
    if (c == '[') {
      ++i_;
      v.kind = Json::Kind::kArray;
      if (eat(']')) return true;
      do {
        Json item;
        if (!value(item, depth + 1)) return false;
        v.items.push_back(std::move(item));
      } while (eat(','));
      return eat(']');
    }
    if (c == '"') {
      v.kind = Json::Kind::kString;
      return string(v.text);
    }
    if (literal("true")) {
      v.kind = Json::Kind::kBool;
      v.boolean = true;
      return true;
    }
    if (literal("false")) {
      v.kind = Json::Kind::kBool;
      return true;
    }
    if (literal("null")) return true;
    const std::size_t start = i_;
    while (i_ < s_.size() && (std::isdigit(static_cast<unsigned char>(s_[i_])) != 0 || s_[i_] == '-' ||
                              s_[i_] == '+' || s_[i_] == '.' || s_[i_] == 'e' || s_[i_] == 'E')) {
      ++i_;
    }
    if (i_ == start) return false;
    v.kind = Json::Kind::kNumber;
    v.text = std::string(s_.substr(start, i_ - start));
    return true;
  }

  std::string_view s_;
  std::size_t i_ = 0;
};

// A count key of obj; absent -> 0, present but not a count -> false.
bool get_count(const Json& obj, std::string_view key, std::uint64_t& out) {
  const Json* v = obj.find(key);
  if (v == nullptr) return true;
  return v->kind == Json::Kind::kNumber && parse_count(v->text, out);
}

std::string get_string(const Json& obj, std::string_view key) {
  const Json* v = obj.find(key);
  return v != nullptr && v->kind == Json::Kind::kString ? v->text : std::string();
}

}  // namespace

Result<RunSummary> parse_summary(std::string_view json) {
  Json root;
  if (!JsonParser(json).parse(root) || root.kind != Json::Kind::kObject) {
    return Status(ErrorCode::kCorrupt, "not a JSON object");
  }
  RunSummary s;
  const Json* input = root.find("input");
  if (input == nullptr || input->kind != Json::Kind::kString) return Status(ErrorCode::kCorrupt, "no \"input\" string");
  s.input = input->text;
  s.digest = get_string(root, "digest");
  for (const auto& [key, field] : {std::pair{"mission_start_ns", &s.mission_start_ns},
                                   std::pair{"mission_end_ns", &s.mission_end_ns},
                                   std::pair{"deadline_misses", &s.deadline_misses}}) {
    if (!get_count(root, key, *field)) return Status(ErrorCode::kCorrupt, std::string("\"") + key + "\" is not a count");
  }
  if (const Json* mods = root.find("modules"); mods != nullptr) {
    if (mods->kind != Json::Kind::kArray) return Status(ErrorCode::kCorrupt, "\"modules\" is not an array");
    for (const Json& m : mods->items) {
      if (m.kind != Json::Kind::kObject) return Status(ErrorCode::kCorrupt, "a \"modules\" entry is not an object");
      ModuleSummary ms;
      ms.name = get_string(m, "name");
      ms.state = get_string(m, "state");
      ms.last_fault = get_string(m, "last_fault");
      for (const auto& [key, field] :
           {std::pair{"steps", &ms.steps}, std::pair{"deadline_misses", &ms.deadline_misses},
            std::pair{"faults", &ms.faults}, std::pair{"dropped", &ms.dropped},
            std::pair{"memory_used_bytes", &ms.memory_used_bytes},
            std::pair{"memory_budget_bytes", &ms.memory_budget_bytes}, std::pair{"cpu_total_ns", &ms.cpu_total_ns},
            std::pair{"cpu_max_ns", &ms.cpu_max_ns}}) {
        if (!get_count(m, key, *field)) {
          return Status(ErrorCode::kCorrupt, "module \"" + ms.name + "\": \"" + key + "\" is not a count");
        }
      }
      ms.has_cpu = m.find("cpu_total_ns") != nullptr && m.find("cpu_max_ns") != nullptr;
      s.modules.push_back(std::move(ms));
    }
  }
  if (const Json* timing = root.find("timing"); timing != nullptr) {
    if (timing->kind != Json::Kind::kObject) return Status(ErrorCode::kCorrupt, "\"timing\" is not an object");
    s.has_timing = true;
    if (const Json* cpu = timing->find("process_cpu_per_mission_s"); cpu != nullptr && cpu->kind == Json::Kind::kNumber) {
      s.process_cpu_per_mission_s = cpu->text;
    }
    const Json* mods = timing->find("modules");
    if (mods != nullptr && mods->kind != Json::Kind::kArray) {
      return Status(ErrorCode::kCorrupt, "\"timing.modules\" is not an array");
    }
    for (const Json& m : mods != nullptr ? mods->items : std::vector<Json>{}) {
      const Json* outs = m.find("outputs");
      if (m.kind != Json::Kind::kObject || outs == nullptr || outs->kind != Json::Kind::kArray) {
        return Status(ErrorCode::kCorrupt, "a \"timing.modules\" entry has no \"outputs\" array");
      }
      for (const Json& o : outs->items) {
        OutputLatency l;
        l.module = get_string(m, "name");
        l.topic = get_string(o, "topic");
        const Json* q = o.find("latency_ns");
        if (o.kind != Json::Kind::kObject || q == nullptr || q->kind != Json::Kind::kObject || !get_count(o, "count", l.count) ||
            !get_count(*q, "p50", l.p50_ns) || !get_count(*q, "p99", l.p99_ns) || !get_count(*q, "max", l.max_ns)) {
          return Status(ErrorCode::kCorrupt, "module \"" + l.module + "\": a timing output is malformed");
        }
        s.latencies.push_back(std::move(l));
      }
    }
  }
  return s;
}

// ---- CPU time ----

std::vector<std::pair<std::string, ModuleCpu>> accumulate_cpu(const std::vector<HealthSample>& samples) {
  std::vector<std::pair<std::string, ModuleCpu>> out;
  std::map<std::string, std::pair<std::size_t, std::uint64_t>> state;  // module -> (index in out, last steps)
  for (const HealthSample& h : samples) {
    auto it = state.find(h.module);
    if (it == state.end()) {
      it = state.emplace(h.module, std::pair{out.size(), std::uint64_t{0}}).first;
      out.emplace_back(h.module, ModuleCpu{});
    }
    ModuleCpu& c = out[it->second.first].second;
    const std::uint64_t prev = it->second.second;
    const std::uint64_t period_steps = h.steps >= prev ? h.steps - prev : h.steps;
    it->second.second = h.steps;
    ++c.messages;
    c.cpu_time_s += static_cast<double>(period_steps) * static_cast<double>(h.cycle_time_mean_ns) / kNsPerS;
    c.cycle_time_max_ns = std::max(c.cycle_time_max_ns, h.cycle_time_max_ns);
  }
  return out;
}

// ---- plots ----

namespace {
// Data spans below this are widened to it (a single point still gets axes).
constexpr double kMinSpan = 1e-6;
}  // namespace

PlotFrame PlotFrame::fit(double x_lo, double x_hi, double y_lo, double y_hi, int left_px, int top_px, int right_px,
                         int bottom_px, bool equal_aspect) {
  PlotFrame f;
  f.left_px_ = left_px;
  f.top_px_ = top_px;
  f.right_px_ = std::max(right_px, left_px + 1);
  f.bottom_px_ = std::max(bottom_px, top_px + 1);
  auto widen = [](double& lo, double& hi) {
    if (!(hi - lo > kMinSpan)) {
      const double mid = 0.5 * (lo + hi);
      lo = mid - kMinSpan;
      hi = mid + kMinSpan;
    }
  };
  widen(x_lo, x_hi);
  widen(y_lo, y_hi);
  const double w_px = f.right_px_ - f.left_px_, h_px = f.bottom_px_ - f.top_px_;
  f.sx_ = w_px / (x_hi - x_lo);
  f.sy_ = h_px / (y_hi - y_lo);
  f.x_lo_ = x_lo;
  f.y_lo_ = y_lo;
  if (equal_aspect) {
    // One scale, the data centred along the axis with room to spare.
    const double s = std::min(f.sx_, f.sy_);
    f.x_lo_ = 0.5 * (x_lo + x_hi) - 0.5 * w_px / s;
    f.y_lo_ = 0.5 * (y_lo + y_hi) - 0.5 * h_px / s;
    f.sx_ = f.sy_ = s;
  }
  return f;
}

double nice_tick(double span, int target_ticks) {
  const double raw = std::max(span, kMinSpan) / std::max(target_ticks, 1);
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  for (const double m : {1.0, 2.0, 2.5, 5.0}) {
    if (m * mag >= raw) return m * mag;
  }
  return 10.0 * mag;
}

namespace {

constexpr int kMarginLeft_px = 90;
constexpr int kMarginRight_px = 30;
constexpr int kMarginTop_px = 50;
constexpr int kMarginBottom_px = 65;
constexpr int kTargetTicks = 8;
constexpr double kDataPadFraction = 0.05;  // of the span, each side
constexpr int kTickLength_px = 6;
constexpr int kLegendRow_px = 22;
constexpr int kLegendSwatch_px = 30;
constexpr int kLegendPad_px = 10;
constexpr int kMarkerRadius_px = 3;
// Text placement: gap between a tick and its label, the baselines of the x
// label and the title, the padding of the rotated y label.
constexpr int kTextGap_px = 5;
constexpr int kXLabelBaselineFromBottom_px = 15;
constexpr int kTitleBaselineAboveAxes_px = 18;
constexpr int kTextPad_px = 2;
constexpr int kLineThickness_px = 2;
constexpr double kTickFontScale = 0.45;
constexpr double kLabelFontScale = 0.6;
constexpr double kTitleFontScale = 0.6;
constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;
const cv::Scalar kBlack(0, 0, 0);
const cv::Scalar kWhite(255, 255, 255);
const cv::Scalar kGrid(225, 225, 225);

std::string tick_text(double v, double tick) {
  const int decimals = tick >= 1.0 ? 0 : std::min(3, static_cast<int>(std::ceil(-std::log10(tick) - 1e-9)));
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, std::abs(v) < tick * 1e-9 ? 0.0 : v);
  return buf;
}

cv::Point px(const PlotFrame& f, double x, double y) {
  return {static_cast<int>(std::lround(f.px_x(x))), static_cast<int>(std::lround(f.px_y(y)))};
}

Result<std::string> encode_png(const cv::Mat& img) {
  std::vector<unsigned char> buf;
  try {
    if (!cv::imencode(".png", img, buf)) return Status(ErrorCode::kInternal, "PNG encoding failed");
  } catch (const cv::Exception& e) {
    return Status(ErrorCode::kInternal, std::string("PNG encoding failed: ") + e.what());
  }
  return std::string(buf.begin(), buf.end());
}

cv::Scalar colour(const std::array<std::uint8_t, 3>& bgr) { return {double(bgr[0]), double(bgr[1]), double(bgr[2])}; }

}  // namespace

Result<std::string> render_plot_png(const Plot& plot, PlotFrame* frame_out) {
  double x_lo = std::numeric_limits<double>::infinity(), x_hi = -x_lo, y_lo = x_lo, y_hi = -x_lo;
  for (const Series& s : plot.series) {
    for (const Point2& p : s.points) {
      if (!std::isfinite(p[0]) || !std::isfinite(p[1])) continue;
      x_lo = std::min(x_lo, p[0]);
      x_hi = std::max(x_hi, p[0]);
      y_lo = std::min(y_lo, p[1]);
      y_hi = std::max(y_hi, p[1]);
    }
  }
  if (!std::isfinite(x_lo)) return Status(ErrorCode::kNotFound, "nothing to plot");
  if (plot.y_from_zero) y_lo = std::min(y_lo, 0.0);
  const double pad_x = kDataPadFraction * (x_hi - x_lo), pad_y = kDataPadFraction * (y_hi - y_lo);
  x_lo -= pad_x;
  x_hi += pad_x;
  if (!plot.y_from_zero || y_lo < 0.0) y_lo -= pad_y;
  y_hi += pad_y;
  const PlotFrame f = PlotFrame::fit(x_lo, x_hi, y_lo, y_hi, kMarginLeft_px, kMarginTop_px,
                                     plot.width_px - kMarginRight_px, plot.height_px - kMarginBottom_px, plot.equal_aspect);
  if (frame_out != nullptr) *frame_out = f;

  cv::Mat img(plot.height_px, plot.width_px, CV_8UC3, kWhite);
  const int px0 = f.left_px(), px1 = f.right_px(), py0 = f.bottom_px(), py1 = f.top_px();
  int base_line = 0;
  // Grid and ticks (the same tick on both axes keeps an equal-aspect grid square).
  const double tx = nice_tick(f.x_hi() - f.x_lo(), kTargetTicks);
  const double ty = plot.equal_aspect ? tx : nice_tick(f.y_hi() - f.y_lo(), kTargetTicks);
  for (double x = std::ceil(f.x_lo() / tx) * tx; x <= f.x_hi(); x += tx) {
    const int xp = px(f, x, 0.0).x;
    cv::line(img, {xp, py1}, {xp, py0}, kGrid, 1);
    cv::line(img, {xp, py0}, {xp, py0 + kTickLength_px}, kBlack, 1);
    const std::string s = tick_text(x, tx);
    const cv::Size sz = cv::getTextSize(s, kFont, kTickFontScale, 1, &base_line);
    cv::putText(img, s, {xp - sz.width / 2, py0 + kTickLength_px + sz.height + kTextGap_px}, kFont, kTickFontScale, kBlack, 1,
                cv::LINE_AA);
  }
  for (double y = std::ceil(f.y_lo() / ty) * ty; y <= f.y_hi(); y += ty) {
    const int yp = px(f, 0.0, y).y;
    cv::line(img, {px0, yp}, {px1, yp}, kGrid, 1);
    cv::line(img, {px0 - kTickLength_px, yp}, {px0, yp}, kBlack, 1);
    const std::string s = tick_text(y, ty);
    const cv::Size sz = cv::getTextSize(s, kFont, kTickFontScale, 1, &base_line);
    cv::putText(img, s, {px0 - kTickLength_px - kTextGap_px - sz.width, yp + sz.height / 2}, kFont, kTickFontScale, kBlack, 1,
                cv::LINE_AA);
  }
  // The data, clipped to the axes.
  cv::Mat area = img(cv::Rect(px0, py1, px1 - px0 + 1, py0 - py1 + 1));
  const cv::Point shift(-px0, -py1);
  for (const Series& s : plot.series) {
    const cv::Scalar c = colour(s.bgr);
    if (s.markers) {
      for (const Point2& p : s.points) {
        if (std::isfinite(p[0]) && std::isfinite(p[1])) cv::circle(area, px(f, p[0], p[1]) + shift, kMarkerRadius_px, c, -1, cv::LINE_AA);
      }
    } else {
      std::vector<cv::Point> line;
      line.reserve(s.points.size());
      auto flush = [&] {
        if (line.size() >= 2) cv::polylines(area, line, false, c, kLineThickness_px, cv::LINE_AA);
        line.clear();
      };
      for (const Point2& p : s.points) {
        if (std::isfinite(p[0]) && std::isfinite(p[1])) {
          line.push_back(px(f, p[0], p[1]) + shift);
        } else {
          flush();  // an invalid sample breaks the line
        }
      }
      flush();
    }
  }
  cv::rectangle(img, {px0, py1}, {px1, py0}, kBlack, 1);
  // Labels: x under the axis, y rotated along it, the title above.
  {
    const cv::Size sz = cv::getTextSize(plot.x_label, kFont, kLabelFontScale, 1, &base_line);
    cv::putText(img, plot.x_label, {(px0 + px1 - sz.width) / 2, plot.height_px - kXLabelBaselineFromBottom_px}, kFont, kLabelFontScale, kBlack, 1,
                cv::LINE_AA);
    const cv::Size ysz = cv::getTextSize(plot.y_label, kFont, kLabelFontScale, 1, &base_line);
    cv::Mat flat(ysz.height + base_line + 2 * kTextPad_px, ysz.width + 2 * kTextPad_px, CV_8UC3, kWhite);
    cv::putText(flat, plot.y_label, {kTextPad_px, ysz.height + kTextPad_px}, kFont, kLabelFontScale, kBlack, 1, cv::LINE_AA);
    cv::Mat up;
    cv::rotate(flat, up, cv::ROTATE_90_COUNTERCLOCKWISE);
    const int top = std::max(0, (py0 + py1 - up.rows) / 2);
    constexpr int kYLabelLeft_px = 8;
    if (top + up.rows <= img.rows && up.cols + kYLabelLeft_px <= px0) {
      up.copyTo(img(cv::Rect(kYLabelLeft_px, top, up.cols, up.rows)));
    }
    double scale = kTitleFontScale;
    constexpr double kMinTitleScale = 0.3, kTitleScaleStep = 0.05;
    while (scale > kMinTitleScale && cv::getTextSize(plot.title, kFont, scale, 1, &base_line).width > px1 - px0) {
      scale -= kTitleScaleStep;
    }
    cv::putText(img, plot.title, {px0, py1 - kTitleBaselineAboveAxes_px}, kFont, scale, kBlack, 1, cv::LINE_AA);
  }
  // Legend, top left inside the axes.
  if (!plot.series.empty()) {
    int text_w = 0;
    for (const Series& s : plot.series) {
      text_w = std::max(text_w, cv::getTextSize(s.label, kFont, kTickFontScale, 1, &base_line).width);
    }
    const int lx = px0 + kLegendPad_px, ly = py1 + kLegendPad_px;
    const int w = kLegendSwatch_px + 3 * kLegendPad_px + text_w;
    const int h = kLegendPad_px + kLegendRow_px * static_cast<int>(plot.series.size());
    cv::rectangle(img, {lx, ly}, {lx + w, ly + h}, kWhite, -1);
    cv::rectangle(img, {lx, ly}, {lx + w, ly + h}, kBlack, 1);
    for (std::size_t i = 0; i < plot.series.size(); ++i) {
      const Series& s = plot.series[i];
      const int y = ly + kLegendRow_px * static_cast<int>(i + 1);
      const cv::Scalar c = colour(s.bgr);
      const int mid_y = y - kLegendRow_px / 4;
      if (s.markers) {
        cv::circle(img, {lx + kLegendPad_px + kLegendSwatch_px / 2, mid_y}, kMarkerRadius_px, c, -1, cv::LINE_AA);
      } else {
        cv::line(img, {lx + kLegendPad_px, mid_y}, {lx + kLegendPad_px + kLegendSwatch_px, mid_y}, c, kLineThickness_px,
                 cv::LINE_AA);
      }
      cv::putText(img, s.label, {lx + 2 * kLegendPad_px + kLegendSwatch_px, y}, kFont, kTickFontScale, kBlack, 1,
                  cv::LINE_AA);
    }
  }
  return encode_png(img);
}

namespace {
constexpr double kScaleBarFraction = 0.2;  // of the image width, rounded to a nice length
constexpr int kScaleBarInset_px = 15;
}  // namespace

Result<std::string> render_cloud_top_png(const std::vector<PlyPoint>& points, int max_side_px, PlotFrame* frame_out) {
  double x_lo = std::numeric_limits<double>::infinity(), x_hi = -x_lo, y_lo = x_lo, y_hi = -x_lo;
  std::size_t finite = 0;
  for (const PlyPoint& p : points) {
    if (!std::isfinite(p.x_m) || !std::isfinite(p.y_m) || !std::isfinite(p.z_m)) continue;
    ++finite;
    x_lo = std::min<double>(x_lo, p.x_m);
    x_hi = std::max<double>(x_hi, p.x_m);
    y_lo = std::min<double>(y_lo, p.y_m);
    y_hi = std::max<double>(y_hi, p.y_m);
  }
  if (finite == 0) return Status(ErrorCode::kNotFound, "the cloud has no finite point");
  const double span_x = std::max(x_hi - x_lo, kMinSpan), span_y = std::max(y_hi - y_lo, kMinSpan);
  const double longer = std::max(span_x, span_y);
  const int w = std::max(1, static_cast<int>(std::lround(max_side_px * span_x / longer)));
  const int h = std::max(1, static_cast<int>(std::lround(max_side_px * span_y / longer)));
  // Pixel centres span the data: point (x_lo, y_hi) lands on pixel (0, 0).
  const PlotFrame f = PlotFrame::fit(x_lo, x_hi, y_lo, y_hi, 0, 0, std::max(w - 1, 1), std::max(h - 1, 1), true);
  if (frame_out != nullptr) *frame_out = f;
  cv::Mat img(h, w, CV_8UC3, kWhite);
  cv::Mat top(h, w, CV_32F, cv::Scalar(-std::numeric_limits<float>::infinity()));
  for (const PlyPoint& p : points) {
    if (!std::isfinite(p.x_m) || !std::isfinite(p.y_m) || !std::isfinite(p.z_m)) continue;
    const long c = std::lround(f.px_x(p.x_m)), r = std::lround(f.px_y(p.y_m));
    if (c < 0 || r < 0 || c >= w || r >= h) continue;
    float& z = top.at<float>(static_cast<int>(r), static_cast<int>(c));
    if (p.z_m <= z) continue;  // seen from above: the highest point wins
    z = p.z_m;
    img.at<cv::Vec3b>(static_cast<int>(r), static_cast<int>(c)) = cv::Vec3b(p.blue, p.green, p.red);
  }
  // Scale bar, bottom left (skipped on images too small to hold it).
  const double bar_m = nice_tick(kScaleBarFraction * w * f.units_per_px_x(), 1);
  const int bar_px = static_cast<int>(std::lround(bar_m / f.units_per_px_x()));
  if (bar_px > 0 && bar_px + 2 * kScaleBarInset_px < w && 3 * kScaleBarInset_px < h) {
    const cv::Point a(kScaleBarInset_px, h - kScaleBarInset_px), b(kScaleBarInset_px + bar_px, h - kScaleBarInset_px);
    cv::line(img, a, b, kBlack, kLineThickness_px);
    cv::putText(img, tick_text(bar_m, bar_m) + " m", {a.x, a.y - kTextGap_px}, kFont, kTickFontScale, kBlack, 1, cv::LINE_AA);
  }
  return encode_png(img);
}

// ---- the report ----

namespace {

constexpr int kTrajectoryWidth_px = 1000;
constexpr int kTrajectoryHeight_px = 800;
constexpr int kSafeVelocityWidth_px = 900;
constexpr int kSafeVelocityHeight_px = 560;
constexpr int kCloudMaxSide_px = 1200;
// Fig. 8: obstacle lengths 0.1..1 m, D_0 = 10, 20, 30 m; lengths sampled
// finely so that the steps of k show.
constexpr double kFig8LengthLo_m = 0.1;
constexpr double kFig8LengthHi_m = 1.0;
constexpr int kFig8Samples = 180;
constexpr std::array<double, 3> kFig8Ranges_m = {10.0, 20.0, 30.0};
// WGS84 equatorial radius: the estimator's equirectangular conversion.
constexpr double kEarthRadius_m = 6378137.0;
constexpr double kDegToRad = std::numbers::pi / 180.0;

constexpr std::array<std::uint8_t, 3> kBlue{200, 90, 30};
constexpr std::array<std::uint8_t, 3> kGreen{40, 140, 40};
constexpr std::array<std::uint8_t, 3> kRed{30, 40, 210};
constexpr std::array<std::uint8_t, 3> kGreyDots{150, 150, 150};
constexpr std::array<std::array<std::uint8_t, 3>, 3> kRangeColours{kBlue, kGreen, kRed};

constexpr std::string_view kPngMagic = "\x89PNG\r\n\x1a\n";

std::string not_produced(const std::string& why) { return "not produced: " + why; }

// A state-estimator parameter's default, as the estimator reads it.
double estimator_default(std::string_view key) {
  for (const config::ParamSpec& p : modules::StateEstimator::kParams) {
    if (p.key == key) return std::strtod(std::string(p.default_value).c_str(), nullptr);
  }
  return 0.0;
}

}  // namespace

Point2 gps_to_enu(double latitude_deg, double longitude_deg) {
  const double lat0 = estimator_default("origin_latitude_deg") * kDegToRad;
  const double lon0 = estimator_default("origin_longitude_deg") * kDegToRad;
  return {(longitude_deg * kDegToRad - lon0) * kEarthRadius_m * std::cos(lat0),
          (latitude_deg * kDegToRad - lat0) * kEarthRadius_m};
}

namespace {

struct OutputsScan {
  bool present = false;
  std::string error;
  std::vector<Point2> estimate;
  std::vector<HealthSample> health;
  std::array<std::uint64_t, msgs::kTopicCount> counts{};
  std::uint64_t count(msgs::TopicId t) const { return counts[static_cast<std::size_t>(t)]; }
};

std::string c_string(const char* p, std::size_t n) { return std::string(p, strnlen(p, n)); }

OutputsScan scan_outputs(const std::string& path) {
  OutputsScan o;
  if (!is_regular_file(path)) {
    o.error = path + ": no such file";
    return o;
  }
  record::McapInput in;
  if (Status st = in.open(path); !st) {
    o.error = path + ": " + st.message();
    return o;
  }
  o.present = true;
  msg::PoseEstimate pose;
  msg::ModuleHealth health;
  runtime::InputSource::Item item{};
  while (in.next(item)) {
    ++o.counts[static_cast<std::size_t>(item.topic)];
    void* target = item.topic == msgs::TopicId::pose     ? static_cast<void*>(&pose)
                   : item.topic == msgs::TopicId::health ? static_cast<void*>(&health)
                                                         : nullptr;
    if (target == nullptr) continue;
    if (Status st = msgs::topic_info(item.topic).codec->deserialize(item.cdr, target); !st) {
      o.error = path + ": " + std::string(msgs::topic_info(item.topic).name) + ": " + st.message();
      continue;  // one bad message does not hide the rest
    }
    if (item.topic == msgs::TopicId::pose) {
      if (pose.frame() == msg::FRAME_WORLD_ENU) o.estimate.push_back({pose.position_m()[0], pose.position_m()[1]});
    } else {
      o.health.push_back({c_string(health.module_name().data(), health.module_name().size()), health.steps(),
                          health.cycle_time_mean_ns(), health.cycle_time_max_ns()});
    }
  }
  if (Status st = in.status(); !st) o.error = path + ": " + st.message();
  return o;
}

struct InputScan {
  std::string error;
  std::vector<Point2> truth;
  std::vector<Point2> gps;
};

InputScan scan_input(const std::string& path) {
  InputScan s;
  if (path.empty()) {
    s.error = "summary.json names no input recording";
    return s;
  }
  if (!is_regular_file(path)) {
    s.error = path + ": no such file (the recording the run replayed; --input overrides it)";
    return s;
  }
  record::McapInput in;
  if (Status st = in.open(path); !st) {
    s.error = path + ": " + st.message();
    return s;
  }
  msg::PoseEstimate pose;
  msg::GpsFix fix;
  runtime::InputSource::Item item{};
  while (in.next(item)) {
    void* target = item.topic == msgs::TopicId::gt_pose ? static_cast<void*>(&pose)
                   : item.topic == msgs::TopicId::gps   ? static_cast<void*>(&fix)
                                                        : nullptr;
    if (target == nullptr) continue;
    if (Status st = msgs::topic_info(item.topic).codec->deserialize(item.cdr, target); !st) continue;
    if (item.topic == msgs::TopicId::gt_pose) {
      s.truth.push_back({pose.position_m()[0], pose.position_m()[1]});
    } else if (fix.fix_type() >= msg::GPS_FIX_2D && std::isfinite(fix.latitude_deg()) &&
               std::isfinite(fix.longitude_deg())) {
      s.gps.push_back(gps_to_enu(fix.latitude_deg(), fix.longitude_deg()));
    }
  }
  if (Status st = in.status(); !st) s.error = path + ": " + st.message();
  return s;
}

std::string bytes_text(std::uint64_t b) {
  constexpr double kKiB = 1024.0;
  if (b < kKiB) return std::to_string(b) + " B";
  if (b < kKiB * kKiB) return format("%.1f KiB", static_cast<double>(b) / kKiB);
  return format("%.1f MiB", static_cast<double>(b) / (kKiB * kKiB));
}

void add_missing(Section& sec, const std::string& why) {
  if (!sec.missing.empty()) sec.missing += '\n';
  sec.missing += not_produced(why);
}

// A PNG product copied next to the report, or why there is none.
bool add_product_png(Inputs& in, Section& sec, const std::string& products, const std::string& name,
                     const std::string& absent_why) {
  const std::string path = products + "/" + name;
  if (!is_regular_file(path)) {
    add_missing(sec, name + ": " + absent_why);
    return false;
  }
  Result<std::string> bytes = read_file(path);
  if (!bytes || bytes->substr(0, kPngMagic.size()) != kPngMagic) {
    const std::string why = !bytes ? bytes.status().message() : path + " is not a PNG file";
    add_missing(sec, name + ": " + why);
    in.warnings.push_back(why);
    return false;
  }
  in.figures.push_back({name, std::move(*bytes)});
  sec.figures.push_back(name);
  return true;
}



}  // namespace

Result<Inputs> load(const Options& options) {
  Inputs in;
  in.options = options;
  const std::string& run = options.run_dir;
  if (!is_directory(run)) return Status(ErrorCode::kNotFound, run + ": no such run directory");
  const std::string summary_path = run + "/summary.json";
  if (!is_regular_file(summary_path)) return Status(ErrorCode::kNotFound, summary_path + ": no such file");
  Result<std::string> summary_text = read_file(summary_path);
  if (!summary_text) return summary_text.status();
  Result<RunSummary> summary = parse_summary(*summary_text);
  if (!summary) return Status(ErrorCode::kCorrupt, summary_path + ": " + summary.status().message());
  in.summary = std::move(*summary);

  const OutputsScan outputs = scan_outputs(run + "/outputs.mcap");
  if (!outputs.error.empty()) in.warnings.push_back(outputs.error);
  const std::string input_path = options.input_override.empty() ? in.summary.input : options.input_override;
  const std::string products = run + "/products";

  // 1. Trajectory.
  {
    Section sec{"trajectory", "1. Trajectory (top view)", {}, {}, {}};
    const InputScan input = scan_input(input_path);
    if (!input.error.empty()) in.warnings.push_back(input.error);
    Plot plot;
    plot.x_label = "east [m]";
    plot.y_label = "north [m]";
    plot.equal_aspect = true;
    plot.width_px = kTrajectoryWidth_px;
    plot.height_px = kTrajectoryHeight_px;
    std::string caption;
    if (!input.truth.empty()) {
      plot.title = "Estimated trajectory over the ground truth (world ENU)";
      plot.series.push_back({"ground truth (rt/gt/pose)", input.truth, kGreen, false});
      caption = "Ground truth: rt/gt/pose of the input recording (" + std::to_string(input.truth.size()) + " poses).";
    } else if (!input.gps.empty()) {
      plot.title = "Estimated trajectory over the GPS fixes (world ENU)";
      plot.series.push_back({"GPS fixes (rt/sensors/gps)", input.gps, kGreyDots, true});
      caption = "No ground truth in the recording: GPS fixes (" + std::to_string(input.gps.size()) +
                ") converted to world ENU by the estimator's equirectangular conversion about its default origin (" +
                format("%.4f", estimator_default("origin_latitude_deg")) + " deg, " +
                format("%.4f", estimator_default("origin_longitude_deg")) + " deg); a run configured with another "
                "origin is offset by the difference.";
    } else {
      caption = input.error.empty() ? "The input recording has neither rt/gt/pose nor GPS fixes."
                                    : "Reference unavailable: " + input.error + ".";
    }
    if (!outputs.estimate.empty()) {
      plot.series.push_back({"estimate (rt/estimation/pose)", outputs.estimate, kRed, false});
      caption += " Estimate: " + std::to_string(outputs.estimate.size()) + " poses of outputs.mcap.";
    } else {
      add_missing(sec, outputs.present ? "no rt/estimation/pose in outputs.mcap (state_estimator not in the graph?)"
                                       : "estimate: " + outputs.error);
    }
    // No series, or only invalid positions: nothing to plot, said so.
    Result<std::string> png = plot.series.empty() ? Result<std::string>(Status(ErrorCode::kNotFound, "nothing to plot"))
                                                  : render_plot_png(plot);
    if (png) {
      in.figures.push_back({"trajectory.png", std::move(*png)});
      sec.figures.push_back("trajectory.png");
      sec.body_html = "<p class=\"caption\">" + html_escape(caption) + "</p>";
    } else {
      add_missing(sec, "trajectory.png: " + png.status().message() + ". " + caption);
    }
    in.sections.push_back(std::move(sec));
  }

  const bool river_tiles = outputs.count(msgs::TopicId::river_map_tile) > 0;
  const std::string river_why = !outputs.present   ? "no outputs.mcap"
                                : !river_tiles     ? "no rt/maps/river_tile in outputs.mcap (no camera, or river_map not in the graph)"
                                                   : "absent from products/ (products not made for this run)";
  // 2. River map.
  {
    Section sec{"river_map", "2. River map (2D)", {}, {}, {}};
    if (add_product_png(in, sec, products, "river_map.png", river_why)) {
      sec.body_html = "<p class=\"caption\">River cells blue, shore red, unobserved light green; north up "
                      "(products/river_map.png, georeferenced by river_map.pgw).</p>";
    }
    in.sections.push_back(std::move(sec));
  }

  // 3. Cloud top view.
  {
    Section sec{"cloud", "3. Registered cloud (top view)", {}, {}, {}};
    const std::string path = products + "/cloud.ply";
    if (!is_regular_file(path)) {
      add_missing(sec, "cloud.ply: " + std::string(!outputs.present ? "no outputs.mcap"
                                                   : outputs.count(msgs::TopicId::registered_cloud) == 0
                                                       ? "no rt/perception/registered_cloud in outputs.mcap (no laser, or laser_registration not in the graph)"
                                                       : "absent from products/ (products not made for this run)"));
    } else {
      Result<std::vector<PlyPoint>> pts = read_ply(path);
      Result<std::string> png = pts ? render_cloud_top_png(*pts, kCloudMaxSide_px) : Result<std::string>(pts.status());
      if (!png) {
        add_missing(sec, "cloud_top.png: " + png.status().message());
        in.warnings.push_back(png.status().message());
      } else {
        in.figures.push_back({"cloud_top.png", std::move(*png)});
        sec.figures.push_back("cloud_top.png");
        sec.body_html = "<p class=\"caption\">" + std::to_string(pts->size()) +
                        " points of products/cloud.ply seen from above (north up), the highest per pixel, coloured by "
                        "height above the water (the PLY's colours).</p>";
      }
    }
    in.sections.push_back(std::move(sec));
  }

  // 4. Width.
  {
    Section sec{"width", "4. River width along the course", {}, {}, {}};
    static_cast<void>(add_product_png(in, sec, products, "width.png", river_why));
    const std::string csv = products + "/river_width.csv";
    if (!is_regular_file(csv)) {
      add_missing(sec, "river_width.csv: " + river_why);
    } else {
      Result<std::string> text = read_file(csv);
      Result<std::vector<eval::WidthRow>> rows =
          text ? eval::parse_width_csv(*text) : Result<std::vector<eval::WidthRow>>(text.status());
      if (!rows) {
        add_missing(sec, "river_width.csv: " + rows.status().message());
        in.warnings.push_back(csv + ": " + rows.status().message());
      } else {
        std::size_t unobserved = 0;
        double sum_m = 0.0, lo_m = std::numeric_limits<double>::infinity(), hi_m = -lo_m;
        for (const eval::WidthRow& r : *rows) {
          if (!r.width_m) {
            ++unobserved;
            continue;
          }
          sum_m += *r.width_m;
          lo_m = std::min(lo_m, *r.width_m);
          hi_m = std::max(hi_m, *r.width_m);
        }
        const std::size_t observed = rows->size() - unobserved;
        sec.body_html = "<table><tr><th>stations</th><th>unobserved</th><th>width min / mean / max [m]</th></tr><tr><td>" +
                        std::to_string(rows->size()) + "</td><td>" + std::to_string(unobserved) + "</td><td>" +
                        (observed == 0 ? std::string("n/a")
                                       : format("%.2f", lo_m) + " / " + format("%.2f", sum_m / static_cast<double>(observed)) +
                                             " / " + format("%.2f", hi_m)) +
                        "</td></tr></table>";
      }
    }
    in.sections.push_back(std::move(sec));
  }

  // 5. Canopy.
  {
    Section sec{"canopy", "5. Canopy height and clearance", {}, {}, {}};
    const std::string why = !outputs.present ? "no outputs.mcap"
                            : outputs.count(msgs::TopicId::canopy_map_tile) == 0 &&
                                      outputs.count(msgs::TopicId::registered_cloud) == 0
                                ? "no rt/maps/canopy_tile nor rt/perception/registered_cloud in outputs.mcap (no laser, or laser_registration not in the graph)"
                                : "absent from products/ (products not made for this run)";
    const bool a = add_product_png(in, sec, products, "canopy_height.png", why);
    const bool b = add_product_png(in, sec, products, "clearance.png", why);
    if (a || b) {
      sec.body_html = "<p class=\"caption\">Canopy top and clearance above the water, one pixel per cell, north up: "
                      "viridis; grey observed with nothing there; black unobserved.</p>";
    }
    in.sections.push_back(std::move(sec));
  }

  // 6. Safe velocity (Fig. 8) with the detection model's default (the paper's) parameters.
  {
    Section sec{"safe_velocity", "6. Safe-velocity curves in force", {}, {}, {}};
    const velocity_limits::DetectionParams base;
    Plot plot;
    plot.title = format("Safe velocity (eq. 6): confidence %.2f, ", base.confidence) + format("L_C %.2g m, ", base.cspace_m) +
                 format("t_a %.2g s, ", base.reaction_s) + format("a %.2g m/s^2, ", base.accel_m_s2) +
                 format("scan %.3g Hz, ", base.scan_rate_hz) + format("sweep %.3g Hz", base.sweep_rate_hz);
    plot.x_label = "obstacle length [m]";
    plot.y_label = "maximum safe velocity [m/s]";
    plot.y_from_zero = true;
    plot.width_px = kSafeVelocityWidth_px;
    plot.height_px = kSafeVelocityHeight_px;
    for (std::size_t r = 0; r < kFig8Ranges_m.size(); ++r) {
      Series s{"D_0 = " + format("%g", kFig8Ranges_m[r]) + " m", {}, kRangeColours[r], false};
      double prev_v = std::numeric_limits<double>::quiet_NaN();
      for (int i = 0; i <= kFig8Samples; ++i) {
        velocity_limits::DetectionParams p = base;
        p.obstacle_length_m = kFig8LengthLo_m + (kFig8LengthHi_m - kFig8LengthLo_m) * i / kFig8Samples;
        p.max_range_m = kFig8Ranges_m[r];
        Result<velocity_limits::DetectionModel> m = velocity_limits::DetectionModel::create(p);
        if (!m) return m.status();
        const double v = m->safe_velocity().velocity_m_s;
        if (std::isfinite(prev_v)) s.points.push_back({p.obstacle_length_m, prev_v});  // a step, not a ramp
        s.points.push_back({p.obstacle_length_m, v});
        prev_v = v;
      }
      plot.series.push_back(std::move(s));
    }
    Result<std::string> png = render_plot_png(plot);
    if (!png) return png.status();
    in.figures.push_back({"safe_velocity.png", std::move(*png)});
    sec.figures.push_back("safe_velocity.png");
    sec.body_html = "<p class=\"caption\">The laser detection model (paper eq. 2-6, modules/velocity_limits/"
                    "detection_confidence.hpp) with its default parameters, those of the paper's Fig. 8.</p>";
    in.sections.push_back(std::move(sec));
  }

  // 7. Modules.
  {
    Section sec{"modules", "7. Modules", {}, {}, {}};
    const std::vector<std::pair<std::string, ModuleCpu>> cpu = accumulate_cpu(outputs.health);
    std::string t = "<table><tr><th>module</th><th>state</th><th>steps</th><th>deadline misses</th><th>faults</th>"
                    "<th>last fault</th><th>dropped</th><th>memory used</th><th>budget</th><th>used %</th>"
                    "<th>CPU time [s]</th><th>longest cycle [ms]</th></tr>";
    // A module whose every period reports a zero longest cycle was not timed
    // (the deterministic replay records steps without their duration).
    auto timed = [&](auto it) { return it != cpu.end() && it->second.cycle_time_max_ns > 0; };
    bool any_timed = false;
    for (auto it = cpu.begin(); it != cpu.end(); ++it) any_timed = any_timed || timed(it);
    bool any_summary_cpu = false;
    for (const ModuleSummary& m : in.summary.modules) {
      const auto c = std::find_if(cpu.begin(), cpu.end(), [&](const auto& e) { return e.first == m.name; });
      const std::string pct = m.memory_budget_bytes == 0
                                  ? "n/a"
                                  : format("%.1f", kPercent * static_cast<double>(m.memory_used_bytes) /
                                                       static_cast<double>(m.memory_budget_bytes));
      t += "<tr><td>" + html_escape(m.name) + "</td><td>" + html_escape(m.state) + "</td><td>" + std::to_string(m.steps) +
           "</td><td>" + std::to_string(m.deadline_misses) + "</td><td>" + std::to_string(m.faults) + "</td><td>" +
           html_escape(m.last_fault.empty() ? "-" : m.last_fault) + "</td><td>" + std::to_string(m.dropped) +
           "</td><td>" + std::to_string(m.memory_used_bytes) + " (" + bytes_text(m.memory_used_bytes) + ")</td><td>" +
           std::to_string(m.memory_budget_bytes) + " (" + bytes_text(m.memory_budget_bytes) + ")</td><td>" + pct +
           "</td><td>" +
           (m.has_cpu    ? format("%.3f", static_cast<double>(m.cpu_total_ns) / kNsPerS)
            : !timed(c) ? "n/a"
                        : format("%.3f", c->second.cpu_time_s)) +
           "</td><td>" +
           (m.has_cpu    ? format("%.3f", static_cast<double>(m.cpu_max_ns) / kNsPerMs)
            : !timed(c) ? "n/a"
                        : format("%.3f", static_cast<double>(c->second.cycle_time_max_ns) / kNsPerMs)) +
           "</td></tr>";
      any_summary_cpu = any_summary_cpu || m.has_cpu;
    }
    t += "</table>";
    sec.body_html = t + (any_summary_cpu ? std::string("<p class=\"caption\">Counters and CPU time from summary.json "
                                                       "(the thread CPU time of each module's steps, summed; longest "
                                                       "cycle: the longest step).</p>")
                                         : "<p class=\"caption\">Counters from summary.json; CPU time from the rt/system/health messages "
                        "in outputs.mcap (mean cycle time x steps per reporting period, summed; longest cycle: the "
                        "maximum over the periods)" +
                    (outputs.health.empty() ? std::string(": none in this run, so n/a")
                     : !any_timed ? std::string(": their cycle times are all 0 (the deterministic replay does not time "
                                                "steps; a --realtime or fly run does), so n/a")
                                  : std::string()) +
                    ".</p>");
    if (in.summary.has_timing) {
      std::string l = "<table><tr><th>module</th><th>output topic</th><th>messages</th><th>latency p50 [ms]</th>"
                      "<th>p99 [ms]</th><th>max [ms]</th></tr>";
      for (const OutputLatency& o : in.summary.latencies) {
        if (o.count == 0) continue;
        l += "<tr><td>" + html_escape(o.module) + "</td><td>" + html_escape(o.topic) + "</td><td>" +
             std::to_string(o.count) + "</td><td>" + format("%.3f", static_cast<double>(o.p50_ns) / kNsPerMs) +
             "</td><td>" + format("%.3f", static_cast<double>(o.p99_ns) / kNsPerMs) + "</td><td>" +
             format("%.3f", static_cast<double>(o.max_ns) / kNsPerMs) + "</td></tr>";
      }
      sec.body_html += l + "</table><p class=\"caption\">Latency from each output's capture time (timestamp_sample) "
                           "to its publication, on the mission clock, from summary.json \"timing\"" +
                       (in.summary.process_cpu_per_mission_s.empty()
                            ? std::string()
                            : "; the whole process used " + html_escape(in.summary.process_cpu_per_mission_s) +
                                  " core-seconds per mission-second") +
                       ".</p>";
    }
    if (in.summary.modules.empty()) add_missing(sec, "summary.json lists no module");
    in.sections.push_back(std::move(sec));
  }
  return in;
}

std::string render_html(const Inputs& in) {
  const RunSummary& s = in.summary;
  const double duration_s =
      s.mission_end_ns >= s.mission_start_ns ? static_cast<double>(s.mission_end_ns - s.mission_start_ns) / kNsPerS : 0.0;
  const std::string input = in.options.input_override.empty() ? s.input : in.options.input_override;
  std::string h;
  h += "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>rivermap mission report</title>\n";
  h += "<style>\n"
       "body { font-family: sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }\n"
       "h1 { border-bottom: 2px solid #357; } h2 { color: #357; margin-top: 1.6em; }\n"
       "table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }\n"
       "th, td { border: 1px solid #bbb; padding: 3px 8px; text-align: left; }\n"
       "th { background: #eef; }\n"
       "img { max-width: 100%; border: 1px solid #ccc; margin: 4px 0; }\n"
       "img.grid { width: 48%; image-rendering: pixelated; }\n"
       ".missing { color: #a33; font-style: italic; white-space: pre-line; }\n"
       ".caption { color: #555; font-size: 0.9em; }\n"
       "</style>\n</head>\n<body>\n";
  h += "<h1>rivermap mission report</h1>\n<table class=\"header\">\n";
  h += "<tr><th>input</th><td>" + html_escape(input) + "</td></tr>\n";
  h += "<tr><th>run directory</th><td>" + html_escape(in.options.run_dir) + "</td></tr>\n";
  h += "<tr><th>mission duration</th><td>" + format("%.3f", duration_s) + " s</td></tr>\n";
  h += "<tr><th>deadline misses</th><td>" + std::to_string(s.deadline_misses) + "</td></tr>\n";
  h += "<tr><th>digest</th><td><code>" + html_escape(s.digest.empty() ? "n/a" : s.digest) + "</code></td></tr>\n";
  h += "</table>\n";
  for (const Section& sec : in.sections) {
    h += "<section id=\"" + sec.id + "\">\n<h2>" + html_escape(sec.title) + "</h2>\n";
    for (const std::string& f : sec.figures) {
      // One pixel per cell: the grids are scaled up to be read.
      const bool grid = f == "river_map.png" || f == "canopy_height.png" || f == "clearance.png";
      h += "<img src=\"" + html_escape(f) + "\" alt=\"" + html_escape(f) + "\"" + (grid ? " class=\"grid\"" : "") + ">\n";
    }
    if (!sec.missing.empty()) h += "<p class=\"missing\">" + html_escape(sec.missing) + "</p>\n";
    h += sec.body_html + "\n</section>\n";
  }
  h += "</body>\n</html>\n";
  return h;
}

Result<std::string> write(const Inputs& in) {
  const std::string& out = in.options.out_dir;
  if (Status st = make_dirs(out); !st) return st;
  for (const Inputs::Figure& f : in.figures) {
    if (Status st = write_file_atomic(out + "/" + f.name, f.png); !st) return st;
  }
  const std::string html_path = out + "/report.html";
  if (Status st = write_file_atomic(html_path, render_html(in)); !st) return st;
  return html_path;
}

}  // namespace rivermap::report

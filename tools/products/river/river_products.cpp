#include "tools/products/river/river_products.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <map>
#include <numbers>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <queue>
#include <sstream>

#include "idl/topics.hpp"
#include "platform/core/atomic_file.hpp"
#include "platform/record/recording.hpp"

namespace rivermap::products {

namespace {
constexpr double kEarthRadius_m = 6378137.0;  // as state_estimator's equirectangular conversion
constexpr double kRadToDeg = 180.0 / std::numbers::pi;
constexpr double kDegToRad = std::numbers::pi / 180.0;
constexpr std::size_t kMaxGridCells = 400'000'000;  // 100 km^2 at 0.5 m: beyond that, a tiling bug
constexpr int kLogOddsOffset = 128;
constexpr int kPadCells = 1;              // empty border: morphology and contours see a closed boundary
constexpr double kSpurHalfWidthFraction = 0.8;  // skeleton ends narrower than this x the median are spurs
constexpr double kMinSmoothHalf_m = 2.0;
constexpr double kMarchStepCells = 0.25;
constexpr double kSimplifyCells = 0.5;    // contour simplification tolerance
constexpr int kLonLatDecimals = 8;        // ~1 mm
constexpr int kMetreDecimals = 3;
// Colours (B, G, R) of Figs. 5b / 11a.
const cv::Vec3b kRiverBgr(200, 90, 30);
const cv::Vec3b kShoreBgr(40, 40, 200);
const cv::Vec3b kUnobservedBgr(170, 235, 190);
// width.png layout [px].
constexpr int kPlotW = 900, kPlotH = 420, kPlotMarginL = 70, kPlotMarginR = 20, kPlotMarginT = 30, kPlotMarginB = 50;
constexpr int kPlotTicks = 5;
constexpr double kPlotFont = 0.45;

using Pt = std::array<double, 2>;

double len(const Pt& a, const Pt& b) { return std::hypot(a[0] - b[0], a[1] - b[1]); }

// Zhang-Suen thinning of a 0/1 image with a zero border, in place; only
// foreground pixels are visited each pass.
void thin(cv::Mat& img) {
  std::vector<int> fg;
  for (int y = 1; y < img.rows - 1; ++y)
    for (int x = 1; x < img.cols - 1; ++x)
      if (img.at<std::uint8_t>(y, x)) fg.push_back(y * img.cols + x);
  const int w = img.cols;
  std::uint8_t* p = img.data;
  std::vector<int> del;
  bool changed = true;
  while (changed) {
    changed = false;
    for (int step = 0; step < 2; ++step) {
      del.clear();
      for (const int i : fg) {
        const int n[8] = {p[i - w], p[i - w + 1], p[i + 1], p[i + w + 1], p[i + w], p[i + w - 1], p[i - 1], p[i - w - 1]};
        int b = 0, a = 0;
        for (int k = 0; k < 8; ++k) {
          b += n[k];
          a += (n[k] == 0 && n[(k + 1) % 8] == 1) ? 1 : 0;
        }
        if (b < 2 || b > 6 || a != 1) continue;
        const bool c1 = step == 0 ? n[0] * n[2] * n[4] == 0 : n[0] * n[2] * n[6] == 0;
        const bool c2 = step == 0 ? n[2] * n[4] * n[6] == 0 : n[0] * n[4] * n[6] == 0;
        if (c1 && c2) del.push_back(i);
      }
      for (const int i : del) p[i] = 0;
      if (!del.empty()) changed = true;
      fg.erase(std::remove_if(fg.begin(), fg.end(), [&](int i) { return p[i] == 0; }), fg.end());
    }
  }
}

// Dijkstra over 8-connected skeleton pixels from src: distances and parents.
void geodesic(const cv::Mat& sk, int src, std::vector<double>& dist, std::vector<int>& prev) {
  const int w = sk.cols;
  dist.assign(static_cast<std::size_t>(sk.rows * sk.cols), std::numeric_limits<double>::infinity());
  prev.assign(dist.size(), -1);
  using Item = std::pair<double, int>;
  std::priority_queue<Item, std::vector<Item>, std::greater<>> q;
  dist[static_cast<std::size_t>(src)] = 0.0;
  q.push({0.0, src});
  const int dx[8] = {1, -1, 0, 0, 1, 1, -1, -1}, dy[8] = {0, 0, 1, -1, 1, -1, 1, -1};
  while (!q.empty()) {
    const auto [d, i] = q.top();
    q.pop();
    if (d > dist[static_cast<std::size_t>(i)]) continue;
    const int x = i % w, y = i / w;
    for (int k = 0; k < 8; ++k) {
      const int nx = x + dx[k], ny = y + dy[k];
      if (nx < 0 || ny < 0 || nx >= sk.cols || ny >= sk.rows || !sk.at<std::uint8_t>(ny, nx)) continue;
      const int j = ny * w + nx;
      const double nd = d + (k < 4 ? 1.0 : std::numbers::sqrt2);
      if (nd < dist[static_cast<std::size_t>(j)]) {
        dist[static_cast<std::size_t>(j)] = nd;
        prev[static_cast<std::size_t>(j)] = i;
        q.push({nd, j});
      }
    }
  }
}

int farthest(const std::vector<double>& dist) {
  int best = -1;
  for (std::size_t i = 0; i < dist.size(); ++i) {
    if (std::isfinite(dist[i]) && (best < 0 || dist[i] > dist[static_cast<std::size_t>(best)])) best = static_cast<int>(i);
  }
  return best;
}

// Resamples a polyline at `step` along its length.
std::vector<Pt> resample(const std::vector<Pt>& in, double step) {
  std::vector<Pt> out;
  if (in.empty()) return out;
  out.push_back(in.front());
  double acc = 0.0, next = step;  // arc length at the segment start, of the next sample
  for (std::size_t i = 1; i < in.size(); ++i) {
    const double l = len(in[i - 1], in[i]);
    for (; l > 0.0 && next <= acc + l; next += step) {
      const double f = (next - acc) / l;
      out.push_back({in[i - 1][0] + f * (in[i][0] - in[i - 1][0]), in[i - 1][1] + f * (in[i][1] - in[i - 1][1])});
    }
    acc += l;
  }
  if (len(out.back(), in.back()) > 1e-9) out.push_back(in.back());
  return out;
}

double path_length(const std::vector<Pt>& p) {
  double s = 0.0;
  for (std::size_t i = 1; i < p.size(); ++i) s += len(p[i - 1], p[i]);
  return s;
}

// Point and unit tangent at arc length s of a polyline with cumulative lengths cum.
Pt at_length(const std::vector<Pt>& p, const std::vector<double>& cum, double s) {
  s = std::clamp(s, 0.0, cum.back());
  const std::size_t i = static_cast<std::size_t>(std::upper_bound(cum.begin(), cum.end(), s) - cum.begin());
  if (i == 0) return p.front();
  if (i >= p.size()) return p.back();
  const double seg = cum[i] - cum[i - 1];
  const double f = seg > 0.0 ? (s - cum[i - 1]) / seg : 0.0;
  return {p[i - 1][0] + f * (p[i][0] - p[i - 1][0]), p[i - 1][1] + f * (p[i][1] - p[i - 1][1])};
}

double sigmoid(double l) { return 1.0 / (1.0 + std::exp(-l)); }

std::string fmt(double v, int decimals) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

class Coords {
 public:
  explicit Coords(const std::optional<GeoAnchor>& a) : anchor_(a) {}
  std::string pair(double e, double n) const {
    std::string s(1, '[');
    if (anchor_) {
      const std::array<double, 2> ll = enu_to_lon_lat(*anchor_, e, n);
      s.append(fmt(ll[0], kLonLatDecimals)).append(",").append(fmt(ll[1], kLonLatDecimals));
    } else {
      s.append(fmt(e, kMetreDecimals)).append(",").append(fmt(n, kMetreDecimals));
    }
    return s.append("]");
  }
  std::string collection_properties() const {
    if (!anchor_) return R"("properties":{"crs":"local","frame":"FRAME_WORLD_ENU","units":"m","coordinates":"[east, north]"})";
    return R"("properties":{"crs":"WGS84","coordinates":"[longitude, latitude]","anchor":{"latitude_deg":)" +
           fmt(anchor_->latitude_deg, kLonLatDecimals) + R"(,"longitude_deg":)" + fmt(anchor_->longitude_deg, kLonLatDecimals) +
           R"(,"altitude_m":)" + fmt(anchor_->altitude_m, kMetreDecimals) + R"(,"east_m":)" + fmt(anchor_->east_m, kMetreDecimals) +
           R"(,"north_m":)" + fmt(anchor_->north_m, kMetreDecimals) + "}}";
  }

 private:
  std::optional<GeoAnchor> anchor_;
};

Pt cell_centre(const RiverGrid& g, double x, double y) {
  return {g.origin_east_m + (x + 0.5) * g.resolution_m, g.origin_north_m + (y + 0.5) * g.resolution_m};
}

double signed_area(const std::vector<Pt>& r) {
  double a = 0.0;
  for (std::size_t i = 0; i < r.size(); ++i) {
    const Pt& p = r[i];
    const Pt& q = r[(i + 1) % r.size()];
    a += p[0] * q[1] - q[0] * p[1];
  }
  return 0.5 * a;
}

std::string ring_json(const Coords& c, std::vector<Pt> ring, bool ccw) {
  if ((signed_area(ring) > 0.0) != ccw) std::reverse(ring.begin(), ring.end());
  std::string s = "[";
  for (const Pt& p : ring) s += c.pair(p[0], p[1]) + ",";
  s += c.pair(ring.front()[0], ring.front()[1]) + "]";  // closed
  return s;
}

cv::Mat river_mask(const RiverGrid& g) {
  cv::Mat m(g.height, g.width, CV_8UC1, cv::Scalar(0));
  for (int y = 0; y < g.height; ++y)
    for (int x = 0; x < g.width; ++x)
      if (g.at(x, y) == RiverGrid::kRiver) m.at<std::uint8_t>(y, x) = 1;
  return m;
}

std::string river_map_geojson(const RiverGrid& g, const Coords& c) {
  cv::Mat mask = river_mask(g);
  std::vector<std::vector<cv::Point>> contours;
  std::vector<cv::Vec4i> hier;
  cv::findContours(mask, contours, hier, cv::RETR_CCOMP, cv::CHAIN_APPROX_NONE);
  const auto to_ring = [&](const std::vector<cv::Point>& ct) {
    std::vector<cv::Point> simple;
    cv::approxPolyDP(ct, simple, kSimplifyCells, true);
    std::vector<Pt> r;
    for (const cv::Point& p : simple) r.push_back(cell_centre(g, p.x, p.y));
    return r;
  };
  std::string out = R"({"type":"FeatureCollection",)" + c.collection_properties() + R"(,"features":[)";
  bool first = true;
  for (std::size_t i = 0; i < contours.size(); ++i) {
    if (hier[i][3] >= 0) continue;  // holes go with their outer ring
    const std::vector<Pt> outer = to_ring(contours[i]);
    if (outer.size() < 3) continue;  // a region of one or two cells has no area to draw
    std::string poly(1, '[');
    poly.append(ring_json(c, outer, true));
    for (int h = hier[i][2]; h >= 0; h = hier[static_cast<std::size_t>(h)][0]) {
      const std::vector<Pt> hole = to_ring(contours[static_cast<std::size_t>(h)]);
      if (hole.size() >= 3) poly.append(",").append(ring_json(c, hole, false));
    }
    poly += "]";
    out += std::string(first ? "" : ",") + R"({"type":"Feature","properties":{"kind":"river"},"geometry":{"type":"Polygon","coordinates":)" +
           poly + "}}";
    first = false;
  }
  // Banks: runs of boundary cells with an observed shore cell among their 8 neighbours.
  std::vector<std::string> lines;
  for (const std::vector<cv::Point>& ct : contours) {
    const std::size_t n = ct.size();
    std::vector<char> bank(n, 0);
    for (std::size_t k = 0; k < n; ++k) {
      for (int dy = -1; dy <= 1 && !bank[k]; ++dy)
        for (int dx = -1; dx <= 1; ++dx)
          if (g.at(ct[k].x + dx, ct[k].y + dy) == RiverGrid::kShore) bank[k] = 1;
    }
    // Start after a non-bank point so that a run is not split at the ring's seam.
    std::size_t start = 0;
    while (start < n && bank[start]) ++start;
    const bool all_bank = start == n;
    if (all_bank) start = 0;
    std::vector<cv::Point> run;
    const auto flush = [&]() {
      if (run.size() >= 2) {
        std::vector<cv::Point> simple;
        cv::approxPolyDP(run, simple, kSimplifyCells, false);
        std::string l = "[";
        for (std::size_t k = 0; k < simple.size(); ++k) {
          const Pt p = cell_centre(g, simple[k].x, simple[k].y);
          l.append(k ? "," : "").append(c.pair(p[0], p[1]));
        }
        lines.push_back(l + "]");
      }
      run.clear();
    };
    for (std::size_t j = 0; j <= n; ++j) {
      const std::size_t k = (start + j) % n;
      if (j < n && bank[k]) {
        run.push_back(ct[k]);
      } else {
        if (all_bank && j == n && !run.empty()) run.push_back(run.front());  // a closed bank
        flush();
      }
    }
  }
  out += std::string(first ? "" : ",") + R"({"type":"Feature","properties":{"kind":"bank"},"geometry":{"type":"MultiLineString","coordinates":[)";
  for (std::size_t i = 0; i < lines.size(); ++i) out.append(i ? "," : "").append(lines[i]);
  out += "]}}]}\n";
  return out;
}

cv::Mat river_map_image(const RiverGrid& g) {
  cv::Mat img(g.height, g.width, CV_8UC3);
  for (int y = 0; y < g.height; ++y) {
    cv::Vec3b* row = img.ptr<cv::Vec3b>(g.height - 1 - y);  // north up
    for (int x = 0; x < g.width; ++x) {
      const RiverGrid::Class k = g.at(x, y);
      row[x] = k == RiverGrid::kRiver ? kRiverBgr : k == RiverGrid::kShore ? kShoreBgr : kUnobservedBgr;
    }
  }
  return img;
}

std::string world_file(const RiverGrid& g) {
  const double r = g.resolution_m;
  std::ostringstream s;
  s.precision(std::numeric_limits<double>::max_digits10);
  s << r << "\n0\n0\n" << -r << "\n"
    << g.origin_east_m + 0.5 * r << "\n"
    << g.origin_north_m + (g.height - 0.5) * r << "\n";
  return s.str();
}

std::string width_csv(const CenterlineResult& c) {
  std::string s = "station_m,width_m,width_sigma_m,east_m,north_m\n";
  for (const WidthStation& w : c.stations) {
    s += fmt(w.station_m, kMetreDecimals) + "," + (w.width_m ? fmt(*w.width_m, kMetreDecimals) : "unobserved") + "," +
         fmt(w.width_sigma_m, kMetreDecimals) + "," + fmt(w.east_m, kMetreDecimals) + "," + fmt(w.north_m, kMetreDecimals) + "\n";
  }
  return s;
}

std::string centerline_geojson(const CenterlineResult& c, const Coords& co) {
  std::string s = R"({"type":"FeatureCollection",)" + co.collection_properties() + R"(,"features":[)";
  s += R"({"type":"Feature","properties":{"kind":"centerline"},"geometry":{"type":"LineString","coordinates":[)";
  for (std::size_t i = 0; i < c.course_m.size(); ++i) s.append(i ? "," : "").append(co.pair(c.course_m[i][0], c.course_m[i][1]));
  s += "]}}";
  for (const WidthStation& w : c.stations) {
    s += R"(,{"type":"Feature","properties":{"kind":"station","station_m":)" + fmt(w.station_m, kMetreDecimals) +
         R"(,"width_m":)" + (w.width_m ? fmt(*w.width_m, kMetreDecimals) : "null") + R"(,"width_sigma_m":)" +
         fmt(w.width_sigma_m, kMetreDecimals) + R"(,"status":")" + (w.width_m ? "observed" : "unobserved") +
         R"("},"geometry":{"type":"Point","coordinates":)" + co.pair(w.east_m, w.north_m) + "}}";
  }
  return s + "]}\n";
}

// A round axis step (1, 2 or 5 times a power of ten) giving about kPlotTicks ticks up to v.
double tick_step(double v) {
  const double raw = v / kPlotTicks;
  const double p = std::pow(10.0, std::floor(std::log10(raw)));
  for (const double m : {1.0, 2.0, 5.0}) {
    if (m * p >= raw) return m * p;
  }
  return 10.0 * p;
}

cv::Mat width_plot(const CenterlineResult& c) {
  cv::Mat img(kPlotH, kPlotW, CV_8UC3, cv::Scalar(255, 255, 255));
  double s_max = 1.0, w_max = 1.0;
  for (const WidthStation& w : c.stations) {
    s_max = std::max(s_max, w.station_m);
    if (w.width_m) w_max = std::max(w_max, *w.width_m + w.width_sigma_m);
  }
  const double s_step = tick_step(s_max), w_step = tick_step(w_max * 1.1);
  s_max = s_step * std::ceil(s_max / s_step);
  w_max = w_step * std::ceil(w_max * 1.1 / w_step);
  const int x0 = kPlotMarginL, x1 = kPlotW - kPlotMarginR, y0 = kPlotH - kPlotMarginB, y1 = kPlotMarginT;
  const auto px = [&](double s, double w) {
    return cv::Point(static_cast<int>(std::lround(x0 + (x1 - x0) * s / s_max)),
                     static_cast<int>(std::lround(y0 - (y0 - y1) * w / w_max)));
  };
  const cv::Scalar black(0, 0, 0), grey(160, 160, 160), blue(200, 90, 30), band(235, 200, 170);
  cv::line(img, {x0, y0}, {x1, y0}, black);
  cv::line(img, {x0, y0}, {x0, y1}, black);
  const int decimals = w_step < 1.0 ? 1 : 0;
  for (double s = 0.0; s <= s_max + 1e-9; s += s_step) {
    cv::putText(img, fmt(s, 0), px(s, 0) + cv::Point(-10, 18), cv::FONT_HERSHEY_SIMPLEX, kPlotFont, black);
  }
  for (double w = 0.0; w <= w_max + 1e-9; w += w_step) {
    cv::putText(img, fmt(w, decimals), px(0, w) + cv::Point(-40, 4), cv::FONT_HERSHEY_SIMPLEX, kPlotFont, black);
    cv::line(img, px(0, w), px(s_max, w), cv::Scalar(230, 230, 230));
  }
  cv::putText(img, "station [m]", {(x0 + x1) / 2 - 40, kPlotH - 10}, cv::FONT_HERSHEY_SIMPLEX, kPlotFont, black);
  cv::putText(img, "river width [m] (band: 1 sigma; grey ticks: unobserved)", {x0, y1 - 10}, cv::FONT_HERSHEY_SIMPLEX,
              kPlotFont, black);
  for (std::size_t i = 0; i < c.stations.size(); ++i) {
    const WidthStation& w = c.stations[i];
    if (!w.width_m) {
      cv::line(img, px(w.station_m, 0), px(w.station_m, 0) + cv::Point(0, -8), grey, 2);
      continue;
    }
    cv::line(img, px(w.station_m, *w.width_m - w.width_sigma_m), px(w.station_m, *w.width_m + w.width_sigma_m), band, 3);
    if (i > 0 && c.stations[i - 1].width_m) {
      cv::line(img, px(c.stations[i - 1].station_m, *c.stations[i - 1].width_m), px(w.station_m, *w.width_m), blue, 2,
               cv::LINE_AA);
    }
    cv::circle(img, px(w.station_m, *w.width_m), 2, blue, cv::FILLED);
  }
  return img;
}

Result<std::string> encode_png(const cv::Mat& img) {
  std::vector<std::uint8_t> buf;
  if (!cv::imencode(".png", img, buf)) return Status(ErrorCode::kInternal, "PNG encoding failed");
  return std::string(buf.begin(), buf.end());
}

}  // namespace

RiverGrid::Class RiverGrid::at(int x, int y) const {
  if (x < 0 || y < 0 || x >= width || y >= height) return kUnobserved;
  const std::size_t i = static_cast<std::size_t>(y) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x);
  if (!observed[i] || log_odds[i] == 0.0f) return kUnobserved;
  return log_odds[i] > 0.0f ? kRiver : kShore;
}

std::array<double, 2> enu_to_lon_lat(const GeoAnchor& a, double east_m, double north_m) {
  const double lat0 = a.latitude_deg * kDegToRad;
  const double lat = lat0 + (north_m - a.north_m) / kEarthRadius_m;
  const double lon = a.longitude_deg * kDegToRad + (east_m - a.east_m) / (kEarthRadius_m * std::cos(lat0));
  return {lon * kRadToDeg, lat * kRadToDeg};
}

Result<std::vector<RiverTile>> read_latest_river_tiles(const std::string& path) {
  record::McapInput in;
  if (Status st = in.open(path); !st) return Status(st.code(), path + ": " + st.message());
  const msgs::TopicInfo& info = msgs::topic_info(msgs::TopicId::river_map_tile);
  msg::RiverMapTile m;
  std::map<std::pair<std::int32_t, std::int32_t>, RiverTile> latest;
  runtime::InputSource::Item item{};
  while (in.next(item)) {
    if (item.topic != msgs::TopicId::river_map_tile) continue;
    if (Status st = info.codec->deserialize(item.cdr, &m); !st) {
      return Status(st.code(), path + ": " + std::string(info.name) + ": " + st.message());
    }
    const std::size_t n = m.size_cells();
    if (n == 0 || m.cells().size() != n * n || !(m.resolution_m() > 0.0f) || !std::isfinite(m.resolution_m()) ||
        !(m.log_odds_scale() > 0.0f) || !std::isfinite(m.log_odds_scale()) || !std::isfinite(m.origin_east_m()) || !std::isfinite(m.origin_north_m())) {
      return Status(ErrorCode::kCorrupt, path + ": a river tile with inconsistent size, resolution or origin");
    }
    const auto key = std::make_pair(m.tile_east(), m.tile_north());
    auto it = latest.find(key);
    if (it != latest.end() && m.timestamp_sample() < it->second.t_ns) continue;
    RiverTile t;
    t.t_ns = m.timestamp_sample();
    t.tile_east = m.tile_east();
    t.tile_north = m.tile_north();
    t.resolution_m = m.resolution_m();
    t.size_cells = m.size_cells();
    t.log_odds_scale = m.log_odds_scale();
    t.origin_east_m = m.origin_east_m();
    t.origin_north_m = m.origin_north_m();
    t.cells.assign(m.cells().begin(), m.cells().end());
    latest[key] = std::move(t);
  }
  if (Status st = in.status(); !st) return Status(st.code(), path + ": " + st.message());
  std::vector<RiverTile> out;
  for (auto& [k, t] : latest) out.push_back(std::move(t));
  return out;
}

Result<std::optional<GeoAnchor>> first_fix_anchor(const std::string& recording, const std::string& pose_mcap,
                                                  bool estimated_pose) {
  constexpr std::uint64_t kAnchorMaxGapNs = 500'000'000;  // a pose this close to the fix stands for it
  std::optional<msg::GpsFix> fix;
  {
    record::McapInput in;
    if (Status st = in.open(recording); !st) return Status(st.code(), recording + ": " + st.message());
    const msgs::TopicInfo& info = msgs::topic_info(msgs::TopicId::gps);
    msg::GpsFix m;
    runtime::InputSource::Item item{};
    while (!fix && in.next(item)) {
      if (item.topic != msgs::TopicId::gps || !info.codec->deserialize(item.cdr, &m)) continue;
      if (m.fix_type() >= msg::GPS_FIX_2D && std::isfinite(m.latitude_deg()) && std::isfinite(m.longitude_deg()) &&
          std::isfinite(m.altitude_m())) {
        fix = m;
      }
    }
    if (Status st = in.status(); !st) return Status(st.code(), recording + ": " + st.message());
  }
  if (!fix) return std::optional<GeoAnchor>();
  record::McapInput in;
  if (Status st = in.open(pose_mcap); !st) return Status(st.code(), pose_mcap + ": " + st.message());
  const msgs::TopicId topic = estimated_pose ? msgs::TopicId::pose : msgs::TopicId::gt_pose;
  const msgs::TopicInfo& info = msgs::topic_info(topic);
  msg::PoseEstimate m;
  std::optional<GeoAnchor> best;
  std::uint64_t best_gap = kAnchorMaxGapNs + 1;
  runtime::InputSource::Item item{};
  while (in.next(item)) {
    if (item.topic != topic || !info.codec->deserialize(item.cdr, &m)) continue;
    const auto& p = m.position_m();
    if (m.frame() != msg::FRAME_WORLD_ENU || !std::isfinite(p[0]) || !std::isfinite(p[1]) || !std::isfinite(p[2])) continue;
    const std::uint64_t t = m.timestamp_sample(), tf = fix->timestamp_sample();
    const std::uint64_t gap = t > tf ? t - tf : tf - t;
    if (gap < best_gap) {
      best_gap = gap;
      best = GeoAnchor{fix->latitude_deg(), fix->longitude_deg(), fix->altitude_m(), p[0], p[1], p[2]};
    }
    if (t > tf + kAnchorMaxGapNs) break;
  }
  if (Status st = in.status(); !st) return Status(st.code(), pose_mcap + ": " + st.message());
  return best;
}

Result<RiverGrid> mosaic(const std::vector<RiverTile>& tiles) {
  if (tiles.empty()) return Status(ErrorCode::kInvalidArgument, "no river map tiles");
  const double res = tiles.front().resolution_m;
  const int n = tiles.front().size_cells;
  RiverGrid g;
  g.resolution_m = res;
  const auto usable = [&](const RiverTile& t) {
    return t.size_cells == n && std::fabs(t.resolution_m - res) <= 1e-6 * res &&
           t.cells.size() == static_cast<std::size_t>(n) * static_cast<std::size_t>(n);
  };
  // Global cell indices of the observed cells' bounding box.
  std::int64_t x_lo = std::numeric_limits<std::int64_t>::max(), y_lo = x_lo, x_hi = std::numeric_limits<std::int64_t>::min(),
               y_hi = x_hi;
  for (const RiverTile& t : tiles) {
    if (!usable(t)) {
      ++g.tiles_skipped;
      continue;
    }
    const std::int64_t gx = std::llround(t.origin_east_m / res), gy = std::llround(t.origin_north_m / res);
    for (int y = 0; y < n; ++y)
      for (int x = 0; x < n; ++x)
        if (t.cells[static_cast<std::size_t>(y * n + x)] != 0) {
          x_lo = std::min(x_lo, gx + x), x_hi = std::max(x_hi, gx + x);
          y_lo = std::min(y_lo, gy + y), y_hi = std::max(y_hi, gy + y);
        }
  }
  if (x_lo > x_hi) return Status(ErrorCode::kInvalidArgument, "the river map tiles hold no observed cell");
  x_lo -= kPadCells, y_lo -= kPadCells, x_hi += kPadCells, y_hi += kPadCells;
  const std::int64_t w = x_hi - x_lo + 1, h = y_hi - y_lo + 1;
  if (static_cast<double>(w) * static_cast<double>(h) > static_cast<double>(kMaxGridCells)) {
    return Status(ErrorCode::kInvalidArgument, "the river map spans " + std::to_string(w) + " x " + std::to_string(h) +
                                                   " cells, more than the products handle");
  }
  g.width = static_cast<int>(w), g.height = static_cast<int>(h);
  g.origin_east_m = static_cast<double>(x_lo) * res;
  g.origin_north_m = static_cast<double>(y_lo) * res;
  g.log_odds.assign(static_cast<std::size_t>(w * h), 0.0f);
  g.observed.assign(static_cast<std::size_t>(w * h), 0);
  for (const RiverTile& t : tiles) {
    if (!usable(t)) continue;
    const std::int64_t gx = std::llround(t.origin_east_m / res) - x_lo, gy = std::llround(t.origin_north_m / res) - y_lo;
    for (int y = 0; y < n; ++y) {
      for (int x = 0; x < n; ++x) {
        const std::uint8_t v = t.cells[static_cast<std::size_t>(y * n + x)];
        if (v == 0) continue;
        const std::size_t i = static_cast<std::size_t>((gy + y) * w + gx + x);
        g.observed[i] = 1;
        g.log_odds[i] = static_cast<float>((v - kLogOddsOffset) * t.log_odds_scale);
      }
    }
  }
  return g;
}

CenterlineResult measure_width(const RiverGrid& g, const RiverProductsOptions& opt) {
  CenterlineResult result;
  if (g.width == 0 || g.height == 0) return result;
  const double res = g.resolution_m;
  cv::Mat mask = river_mask(g);
  const cv::Mat k3 = cv::getStructuringElement(cv::MORPH_RECT, {3, 3});
  cv::morphologyEx(mask, mask, cv::MORPH_CLOSE, k3);
  cv::morphologyEx(mask, mask, cv::MORPH_OPEN, k3);
  cv::Mat labels, stats, centroids, dist;
  const int count = cv::connectedComponentsWithStats(mask, labels, stats, centroids, 8, CV_32S);
  cv::distanceTransform(mask, dist, cv::DIST_L2, cv::DIST_MASK_PRECISE);

  // One course per region.
  std::vector<std::vector<Pt>> courses;
  std::vector<double> dd;
  std::vector<int> prev;
  for (int label = 1; label < count; ++label) {
    const int bx = stats.at<int>(label, cv::CC_STAT_LEFT), by = stats.at<int>(label, cv::CC_STAT_TOP);
    const int bw = stats.at<int>(label, cv::CC_STAT_WIDTH), bh = stats.at<int>(label, cv::CC_STAT_HEIGHT);
    cv::Mat sk(bh + 2, bw + 2, CV_8UC1, cv::Scalar(0));
    for (int y = 0; y < bh; ++y)
      for (int x = 0; x < bw; ++x)
        if (labels.at<int>(by + y, bx + x) == label) sk.at<std::uint8_t>(y + 1, x + 1) = 1;
    thin(sk);
    int any = -1;
    for (int i = 0; i < sk.rows * sk.cols && any < 0; ++i)
      if (sk.data[i]) any = i;
    if (any < 0) continue;
    geodesic(sk, any, dd, prev);
    const int a = farthest(dd);
    geodesic(sk, a, dd, prev);
    const int b = farthest(dd);
    std::vector<Pt> path;
    std::vector<double> half;
    for (int i = b; i >= 0; i = prev[static_cast<std::size_t>(i)]) {
      const int x = i % sk.cols - 1 + bx, y = i / sk.cols - 1 + by;
      path.push_back(cell_centre(g, x, y));
      half.push_back(dist.at<float>(y, x) * res);
    }
    if (path.size() < 2) continue;
    std::vector<double> sorted = half;
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<std::ptrdiff_t>(sorted.size() / 2), sorted.end());
    const double half_m = sorted[sorted.size() / 2];
    // Spurs into the corners of a region's end run where the river is narrower than its course.
    std::size_t first = 0, last = path.size() - 1;
    while (first < last && half[first] < kSpurHalfWidthFraction * half_m) ++first;
    while (last > first && half[last] < kSpurHalfWidthFraction * half_m) --last;
    path = std::vector<Pt>(path.begin() + static_cast<std::ptrdiff_t>(first), path.begin() + static_cast<std::ptrdiff_t>(last) + 1);
    if (path.size() < 2) continue;
    // Smooth (uniform samples, moving average shrinking at the ends), then trim the ends.
    std::vector<Pt> u = resample(path, res);
    const int k = std::max(1, static_cast<int>(std::lround(std::max(kMinSmoothHalf_m, half_m) / res)));
    std::vector<Pt> sm(u.size());
    for (std::size_t i = 0; i < u.size(); ++i) {
      const int r = std::min<int>({k, static_cast<int>(i), static_cast<int>(u.size() - 1 - i)});
      Pt s{0.0, 0.0};
      for (int j = -r; j <= r; ++j) s[0] += u[i + j][0], s[1] += u[i + j][1];
      sm[i] = {s[0] / (2 * r + 1), s[1] / (2 * r + 1)};
    }
    if (path_length(sm) < opt.min_course_m) continue;
    courses.push_back(std::move(sm));
  }
  if (courses.empty()) return result;

  // Chain the regions into one course.
  const auto start_cost = [&](const Pt& p) {
    if (opt.start_hint_m) return len(p, *opt.start_hint_m);
    return p[0] + 1e-6 * p[1];  // westmost, then southmost
  };
  std::vector<bool> used(courses.size(), false);
  std::vector<Pt> line;
  for (std::size_t n = 0; n < courses.size(); ++n) {
    std::size_t best = 0;
    bool reverse = false;
    double best_cost = std::numeric_limits<double>::infinity();
    for (std::size_t i = 0; i < courses.size(); ++i) {
      if (used[i]) continue;
      for (int e = 0; e < 2; ++e) {
        const Pt& p = e == 0 ? courses[i].front() : courses[i].back();
        const double cost = line.empty() ? start_cost(p) : len(line.back(), p);
        if (cost < best_cost) best_cost = cost, best = i, reverse = e == 1;
      }
    }
    used[best] = true;
    std::vector<Pt> c = courses[best];
    if (reverse) std::reverse(c.begin(), c.end());
    line.insert(line.end(), c.begin(), c.end());
  }
  result.course_m = line;

  // Stations.
  std::vector<double> cum(line.size(), 0.0);
  for (std::size_t i = 1; i < line.size(); ++i) cum[i] = cum[i - 1] + len(line[i - 1], line[i]);
  const double step = kMarchStepCells * res;
  const double cell_var = res * res / 12.0;
  const double pose_var = opt.pose_sigma_m ? *opt.pose_sigma_m * *opt.pose_sigma_m : 0.0;
  const auto cell_of = [&](const Pt& p) {
    return std::array<int, 2>{static_cast<int>(std::floor((p[0] - g.origin_east_m) / res)),
                              static_cast<int>(std::floor((p[1] - g.origin_north_m) / res))};
  };
  const auto lo_at = [&](const std::array<int, 2>& c) {
    return static_cast<double>(g.log_odds[static_cast<std::size_t>(c[1]) * static_cast<std::size_t>(g.width) +
                                          static_cast<std::size_t>(c[0])]);
  };
  for (double s = 0.0; s <= cum.back() + 1e-9; s += opt.station_spacing_m) {
    WidthStation w;
    w.station_m = s;
    const Pt p = at_length(line, cum, s);
    w.east_m = p[0], w.north_m = p[1];
    const Pt a = at_length(line, cum, s - 0.5 * opt.station_spacing_m);
    const Pt b = at_length(line, cum, s + 0.5 * opt.station_spacing_m);
    const double tl = len(a, b);
    const std::array<int, 2> c0 = cell_of(p);
    if (tl <= 0.0 || g.at(c0[0], c0[1]) != RiverGrid::kRiver) {
      result.stations.push_back(w);  // no river under the station
      continue;
    }
    const Pt normal{-(b[1] - a[1]) / tl, (b[0] - a[0]) / tl};
    double width = 0.0, var = 0.0;
    bool observed = true;
    for (const double sign : {1.0, -1.0}) {
      double last_river = lo_at(c0);
      bool found = false;
      for (int i = 1;; ++i) {
        const double d = i * step;
        const std::array<int, 2> c = cell_of({p[0] + sign * d * normal[0], p[1] + sign * d * normal[1]});
        const RiverGrid::Class k = g.at(c[0], c[1]);
        if (k == RiverGrid::kRiver) {
          last_river = lo_at(c);
          continue;
        }
        if (k == RiverGrid::kShore) {
          const double q = (1.0 - sigmoid(last_river)) + (1.0 - sigmoid(-lo_at(c)));
          width += d - 0.5 * step;
          var += cell_var + res * res * q + pose_var;
          found = true;
        }
        break;
      }
      observed = observed && found;
    }
    if (observed) w.width_m = width;
    w.width_sigma_m = std::sqrt(var);
    result.stations.push_back(w);
  }
  return result;
}

Result<RiverProductsSummary> write_river_products(const RiverProductsInput& input, const std::string& dir) {
  if (!(input.options.station_spacing_m > 0.0)) {
    return Status(ErrorCode::kInvalidArgument, "station_spacing_m must be positive");
  }
  Result<RiverGrid> grid = mosaic(input.tiles);
  if (!grid) return grid.status();
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (!std::filesystem::is_directory(dir)) {
    return Status(ErrorCode::kIo, "cannot create the products directory " + dir + (ec ? ": " + ec.message() : ""));
  }
  const Coords coords(input.anchor);
  const CenterlineResult width = measure_width(*grid, input.options);
  Result<std::string> map_png = encode_png(river_map_image(*grid));
  if (!map_png) return map_png.status();
  Result<std::string> width_png = encode_png(width_plot(width));
  if (!width_png) return width_png.status();
  const std::vector<std::pair<std::string, std::string>> files = {
      {"river_map.png", *map_png},
      {"river_map.pgw", world_file(*grid)},
      {"river_map.geojson", river_map_geojson(*grid, coords)},
      {"river_width.csv", width_csv(width)},
      {"centerline.geojson", centerline_geojson(width, coords)},
      {"width.png", *width_png},
  };
  RiverProductsSummary sum;
  for (const auto& [name, bytes] : files) {
    if (Status st = write_file_atomic(dir + "/" + name, bytes); !st) return st;
    sum.files.push_back(dir + "/" + name);
  }
  for (int y = 0; y < grid->height; ++y) {
    for (int x = 0; x < grid->width; ++x) {
      const RiverGrid::Class k = grid->at(x, y);
      (k == RiverGrid::kRiver ? sum.river_cells : k == RiverGrid::kShore ? sum.shore_cells : sum.unobserved_cells)++;
    }
  }
  sum.tiles_skipped = grid->tiles_skipped;
  sum.course_length_m = path_length(width.course_m);
  sum.stations = width.stations.size();
  for (const WidthStation& w : width.stations) sum.stations_unobserved += w.width_m ? 0 : 1;
  return sum;
}

}  // namespace rivermap::products

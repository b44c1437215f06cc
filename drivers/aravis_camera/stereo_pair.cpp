#include "drivers/aravis_camera/stereo_pair.hpp"

#include <algorithm>
#include <cstring>

namespace rivermap::drivers::aravis_camera {
namespace {

// Copies a plane into one whose data already has the capacity (no allocation).
void copy_plane(const msg::ImagePlane& src, msg::ImagePlane& dst) {
  dst.width_px(src.width_px());
  dst.height_px(src.height_px());
  dst.encoding(src.encoding());
  dst.stride_bytes(src.stride_bytes());
  dst.exposure_us(src.exposure_us());
  dst.gain_db(src.gain_db());
  dst.data().resize(src.data().size());
  if (!src.data().empty()) std::memcpy(dst.data().data(), src.data().data(), src.data().size());
}

TimeNs abs_diff(TimeNs a, TimeNs b) { return a > b ? a - b : b - a; }

}  // namespace

// ---- StereoMatcher ------------------------------------------------------------------

void StereoMatcher::reserve(std::size_t bytes) {
  for (Side& side : sides_) {
    for (Slot& s : side.slots) s.plane.data().reserve(bytes);
  }
  pair_.left().data().reserve(bytes);
  pair_.right().data().reserve(bytes);
}

void StereoMatcher::drop(std::size_t side, Slot& s) {
  if (!s.used) return;
  s.used = false;
  ++unmatched_[side];
}

void StereoMatcher::clear() {
  for (std::size_t i = 0; i < 2; ++i) {
    for (Slot& s : sides_[i].slots) drop(i, s);
  }
}

bool StereoMatcher::push(bool right, const msg::Image& image, TimeNs now_ns) {
  const std::size_t me = right ? 1 : 0;
  const std::size_t other = 1 - me;
  const TimeNs t = image.timestamp_sample();
  if (image.plane().data().size() > pair_.left().data().capacity()) {
    ++unmatched_[me];  // larger than reserve(): never copied (that would allocate)
    return false;
  }
  // The other side's images older than t - tolerance can match nothing any
  // more: this side's later images are later still.
  Slot* best = nullptr;
  for (Slot& s : sides_[other].slots) {
    if (!s.used) continue;
    if (s.t_ns + tolerance_ns_ < t) {
      drop(other, s);
      continue;
    }
    if (abs_diff(s.t_ns, t) <= tolerance_ns_ && (best == nullptr || abs_diff(s.t_ns, t) < abs_diff(best->t_ns, t))) {
      best = &s;
    }
  }
  if (best != nullptr) {
    // Pending images of the other side older than the match are skipped.
    for (Slot& s : sides_[other].slots) {
      if (s.used && &s != best && s.t_ns < best->t_ns) drop(other, s);
    }
    const msg::ImagePlane& mine = image.plane();
    copy_plane(right ? best->plane : mine, pair_.left());
    copy_plane(right ? mine : best->plane, pair_.right());
    pair_.timestamp_sample(std::min(t, best->t_ns) + abs_diff(t, best->t_ns) / 2);
    pair_.timestamp(now_ns);
    pair_.frame_seq(static_cast<std::uint32_t>(pairs_++));
    best->used = false;
    return true;
  }
  // Keep it; a full side drops its oldest.
  Slot* slot = nullptr;
  for (Slot& s : sides_[me].slots) {
    if (!s.used) {
      slot = &s;
      break;
    }
  }
  if (slot == nullptr) {
    slot = &*std::min_element(sides_[me].slots.begin(), sides_[me].slots.end(),
                              [](const Slot& a, const Slot& b) { return a.t_ns < b.t_ns; });
    drop(me, *slot);
  }
  slot->used = true;
  slot->t_ns = t;
  copy_plane(image.plane(), slot->plane);
  return false;
}

// ---- StereoPair ---------------------------------------------------------------------

StereoPair::StereoPair(const StereoConfig& config, CameraApi& left, CameraApi& right, const Clock& clock,
                       PairCallback on_pair)
    : clock_(clock),
      on_pair_(std::move(on_pair)),
      left_([&] {
              CameraConfig c = config.left;
              c.camera_frame = msg::FRAME_CAMERA_LEFT;
              return c;
            }(),
            left, clock, [this](const msg::Image& img, const FrameMeta&) { on_image(false, img); }),
      right_([&] {
               CameraConfig c = config.right;
               c.camera_frame = msg::FRAME_CAMERA_RIGHT;
               return c;
             }(),
             right, clock, [this](const msg::Image& img, const FrameMeta&) { on_image(true, img); }) {
  const double fps = std::max(config.left.fps, 0.1);
  matcher_.set_tolerance(config.match_tolerance_ns != 0 ? config.match_tolerance_ns
                                                        : static_cast<TimeNs>(0.5e9 / fps));
}

Result<StereoConfig> StereoPair::config_from(const config::Config& cfg) {
  auto base = AravisCameraDriver::config_from(cfg);
  if (!base) return base.status();
  auto section = cfg.section("aravis_stereo", kStereoParams);
  if (!section) return section.status();
  StereoConfig c;
  c.left = *base;
  c.right = *base;
  c.left.device = section->get_string("left_device");
  c.right.device = section->get_string("right_device");
  if (c.left.device.empty() || c.right.device.empty()) {
    return Status(ErrorCode::kConfig, cfg.origin() + ": aravis_stereo.left_device and aravis_stereo.right_device " +
                                          "must both name a camera");
  }
  c.match_tolerance_ns = static_cast<TimeNs>(section->get_double("match_tolerance_us") * 1000.0);
  return c;
}

void StereoPair::prepare() {
  const CameraSettings l = left_.settings(), r = right_.settings();
  const std::size_t bytes = std::max(l.payload_bytes, r.payload_bytes);
  std::lock_guard lock(mu_);
  if (bytes > reserved_bytes_) {
    matcher_.reserve(bytes);
    reserved_bytes_ = bytes;
  }
}

Status StereoPair::connect() {
  Status sl = left_.connect();
  Status sr = right_.connect();
  prepare();
  if (!sl) return sl;
  return sr;
}

void StereoPair::on_image(bool right, const msg::Image& image) {
  if (!right) ++left_images_;
  bool paired = false;
  {
    std::lock_guard lock(mu_);
    if (image.plane().data().size() > reserved_bytes_) {
      // A camera reconnected with a larger region inside its poll_once.
      // Growing the slots allocates; it happens once per geometry change.
      matcher_.reserve(image.plane().data().size());
      reserved_bytes_ = image.plane().data().size();
    }
    paired = matcher_.push(right, image, clock_.now_ns());
  }
  if (paired && on_pair_) on_pair_(matcher_.pair());
}

bool StereoPair::poll_once(int timeout_ms) {
  const std::uint64_t before = left_images_;
  if (!left_.poll_once(timeout_ms)) return false;
  const bool left_delivered = left_images_ != before;
  return right_.poll_once(left_delivered ? 0 : std::min(timeout_ms, 5));
}

void StereoPair::run() {
  while (poll_once(50)) {
  }
  stop();
}

void StereoPair::request_stop() {
  left_.request_stop();
  right_.request_stop();
}

void StereoPair::stop() {
  left_.stop();
  right_.stop();
}

Status StereoPair::software_trigger() {
  Status sl = left_.software_trigger();
  Status sr = right_.software_trigger();
  if (!sl) return sl;
  return sr;
}

StereoHealth StereoPair::health() const {
  StereoHealth h;
  h.left = left_.health();
  h.right = right_.health();
  std::lock_guard lock(mu_);
  h.pairs = matcher_.pairs();
  h.unmatched_left = matcher_.unmatched_left();
  h.unmatched_right = matcher_.unmatched_right();
  return h;
}

}  // namespace rivermap::drivers::aravis_camera

#include "drivers/aravis_camera/aravis_camera.hpp"

#include <algorithm>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>

namespace rivermap::drivers::aravis_camera {
namespace {

constexpr std::string_view kScheme = "aravis://";
constexpr int kBackoffInitialMs = 100;
constexpr int kReconnectStalls = 3;  // silent this many stall timeouts: reopen the camera
constexpr int kPollSliceMs = 100;    // run(): longest single wait, so stop requests are seen

const config::ParamSpec* find_param(std::string_view key) {
  for (const config::ParamSpec& p : kParams) {
    if (p.key == key) return &p;
  }
  return nullptr;
}

int hex_digit(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

// %XX decoding; false on a malformed escape.
bool percent_decode(std::string_view in, std::string& out) {
  out.clear();
  for (std::size_t i = 0; i < in.size(); ++i) {
    if (in[i] != '%') {
      out += in[i];
      continue;
    }
    if (i + 2 >= in.size()) return false;
    const int hi = hex_digit(in[i + 1]);
    const int lo = hex_digit(in[i + 2]);
    if (hi < 0 || lo < 0) return false;
    out += static_cast<char>(hi * 16 + lo);
    i += 2;
  }
  return true;
}

std::string format_number(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", v);
  return buf;
}

// Index of `value` in "a|b|c", or -1.
int choice_index(std::string_view choices, std::string_view value) {
  int i = 0;
  while (true) {
    const std::size_t bar = choices.find('|');
    const std::string_view c = choices.substr(0, bar);
    if (c == value) return i;
    if (bar == std::string_view::npos) return -1;
    choices.remove_prefix(bar + 1);
    ++i;
  }
}

// Writes one parameter (already validated) into the config.
void apply(CameraConfig& c, std::string_view key, double number, std::string_view text) {
  if (key == "device") {
    c.device = std::string(text);
  } else if (key == "pixel_format") {
    if (const PixelFormatInfo* f = find_encoding(text)) c.encoding = f->encoding;
  } else if (key == "exposure_us") {
    c.exposure_us = number;
  } else if (key == "gain_db") {
    c.gain_db = number;
  } else if (key == "fps") {
    c.fps = number;
  } else if (key == "buffers") {
    c.buffers = static_cast<int>(number);
  } else if (key == "trigger") {
    c.trigger = text == "software" ? TriggerMode::kSoftware : text == "line0" ? TriggerMode::kLine0 : TriggerMode::kFree;
  } else if (key == "stall_timeout_ms") {
    c.stall_timeout_ms = static_cast<int>(number);
  } else if (key == "backoff_max_ms") {
    c.backoff_max_ms = static_cast<int>(number);
  } else if (key == "frame_id") {
    c.camera_frame = text == "camera_right" ? msg::FRAME_CAMERA_RIGHT : msg::FRAME_CAMERA_LEFT;
  }
}

std::string known_query_keys() {
  std::string keys;
  for (const config::ParamSpec& p : kParams) {
    if (p.key == "device") continue;
    if (!keys.empty()) keys += ", ";
    keys += p.key;
  }
  return keys;
}

Status uri_error(std::string_view uri, const std::string& what) {
  return Status(ErrorCode::kInvalidArgument, "aravis URI '" + std::string(uri) + "': " + what);
}

}  // namespace

// ---- URI --------------------------------------------------------------------------

Result<CameraConfig> parse_uri(std::string_view uri, const CameraConfig& base) {
  if (uri.substr(0, kScheme.size()) != kScheme) return uri_error(uri, "expected aravis://DEVICE[?key=value&...]");
  std::string_view rest = uri.substr(kScheme.size());
  const std::size_t q = rest.find('?');
  const std::string_view host = rest.substr(0, q);
  CameraConfig c = base;
  std::string decoded;
  if (host.empty()) return uri_error(uri, "no device (an IPv4 address or an Aravis device id)");
  if (!percent_decode(host, decoded)) return uri_error(uri, "malformed %-escape in the device");
  if (decoded.empty()) return uri_error(uri, "empty device");
  c.device = decoded;
  if (q == std::string_view::npos) return c;
  std::string_view query = rest.substr(q + 1);
  std::array<bool, kParams.size()> seen{};
  while (!query.empty()) {
    const std::size_t amp = query.find('&');
    const std::string_view item = query.substr(0, amp);
    query = amp == std::string_view::npos ? std::string_view() : query.substr(amp + 1);
    if (item.empty()) continue;
    const std::size_t eq = item.find('=');
    const std::string_view key = item.substr(0, eq);
    const config::ParamSpec* spec = find_param(key);
    if (spec == nullptr || key == "device") {
      return uri_error(uri, "unknown key '" + std::string(key) + "' (keys: " + known_query_keys() + ")");
    }
    const std::size_t idx = static_cast<std::size_t>(spec - kParams.data());
    if (seen[idx]) return uri_error(uri, "key '" + std::string(key) + "' given twice");
    seen[idx] = true;
    if (eq == std::string_view::npos) return uri_error(uri, "key '" + std::string(key) + "' has no value");
    if (!percent_decode(item.substr(eq + 1), decoded)) {
      return uri_error(uri, "key '" + std::string(key) + "': malformed %-escape");
    }
    std::string unit;
    if (!spec->unit.empty() && spec->unit != "1") {
      unit = " ";
      unit += spec->unit;
    }
    double number = 0;
    if (spec->type == config::ParamType::kDouble || spec->type == config::ParamType::kInt) {
      const char* b = decoded.data();
      const char* e = decoded.data() + decoded.size();
      std::from_chars_result r{};
      if (spec->type == config::ParamType::kInt) {
        std::int64_t v = 0;
        r = std::from_chars(b, e, v);
        number = static_cast<double>(v);
      } else {
        r = std::from_chars(b, e, number);
      }
      if (decoded.empty() || r.ec != std::errc() || r.ptr != e || !std::isfinite(number)) {
        return uri_error(uri, "key '" + std::string(key) + "' = '" + decoded + "' is not " +
                                  (spec->type == config::ParamType::kInt ? "an integer" : "a number"));
      }
      if (number < spec->min || number > spec->max) {
        return uri_error(uri, "key '" + std::string(key) + "' = " + decoded + " is outside the allowed range [" +
                                  format_number(spec->min) + ", " + format_number(spec->max) + "]" + unit);
      }
    } else if (spec->type == config::ParamType::kEnum) {
      if (choice_index(spec->choices, decoded) < 0) {
        return uri_error(uri, "key '" + std::string(key) + "' = '" + decoded + "' is not one of " +
                                  std::string(spec->choices));
      }
    }
    apply(c, key, number, decoded);
  }
  return c;
}

// ---- TimestampMapper ---------------------------------------------------------------

void TimestampMapper::reset() {
  valid_ = false;
  offset_ns_ = 0;
  start_n_ = 0;
  window_n_ = 0;
  window_min_ns_ = 0;
  late_run_ = 0;
  last_device_ns_ = 0;
}

TimeNs TimestampMapper::host_to_mission(std::uint64_t host_ns) const {
  const std::int64_t t = static_cast<std::int64_t>(host_ns) + host_offset_ns_;
  return t > 0 ? static_cast<TimeNs>(t) : 0;
}

TimestampMapper::Stamp TimestampMapper::stamp(std::uint64_t device_ns, std::uint64_t system_ns,
                                              TimeNs arrival_fallback_ns, std::uint64_t exposure_ns) {
  const TimeNs arrival = system_ns != 0 ? host_to_mission(system_ns) : arrival_fallback_ns;
  const std::int64_t half = static_cast<std::int64_t>(exposure_ns / 2);
  if (device_ns == 0) {
    const std::int64_t t = static_cast<std::int64_t>(arrival) - half;
    return {t > 0 ? static_cast<TimeNs>(t) : 0, false};
  }
  const std::int64_t cand =
      static_cast<std::int64_t>(arrival) - static_cast<std::int64_t>(device_ns) - static_cast<std::int64_t>(exposure_ns);
  const bool went_back = valid_ && device_ns < last_device_ns_;
  last_device_ns_ = device_ns;
  if (valid_) {
    if (went_back) {
      valid_ = false;  // the device clock was reset
    } else if (cand > offset_ns_ + kJumpNs) {
      // Later than possible: a stalled transfer (stamp it with the estimate),
      // or, several in a row, a device clock that stopped or stepped back.
      if (++late_run_ >= kJumpFrames) valid_ = false;
    } else {
      late_run_ = 0;
    }
    if (!valid_) ++resyncs_;
  }
  if (!valid_) {
    valid_ = true;
    offset_ns_ = cand;
    start_n_ = 1;
    window_n_ = 0;
    late_run_ = 0;
  } else if (late_run_ == 0) {
    // An earlier frame than the estimate allows: follow at once. Later ones
    // move it only through a window's minimum (a device clock slower than
    // the host's).
    offset_ns_ = std::min(offset_ns_, cand);
    if (start_n_ < kStartFrames) {
      ++start_n_;
    } else {
      window_min_ns_ = window_n_ == 0 ? cand : std::min(window_min_ns_, cand);
      if (++window_n_ >= kWindowFrames) {
        offset_ns_ = window_min_ns_;
        window_n_ = 0;
      }
    }
  }
  const std::int64_t t = static_cast<std::int64_t>(device_ns) + offset_ns_ + half;
  return {t > 0 ? static_cast<TimeNs>(t) : 0, true};
}

// ---- AravisCameraDriver ------------------------------------------------------------

AravisCameraDriver::AravisCameraDriver(const CameraConfig& config, CameraApi& api, const Clock& clock,
                                       ImageCallback on_image)
    : config_(config), api_(api), clock_(clock), on_image_(std::move(on_image)), format_(find_encoding(config.encoding)) {
  if (format_ == nullptr) format_ = &kPixelFormats[0];
  msg_.camera_frame(config_.camera_frame);
  msg_.plane().encoding(format_->encoding);
  msg_.plane().exposure_us(std::numeric_limits<float>::quiet_NaN());
  msg_.plane().gain_db(std::numeric_limits<float>::quiet_NaN());
}

AravisCameraDriver::~AravisCameraDriver() { stop(); }

Result<CameraConfig> AravisCameraDriver::config_from(const config::Config& cfg) {
  auto section = cfg.section("aravis_camera", kParams);
  if (!section) return section.status();
  CameraConfig c;
  for (const config::ParamSpec& p : kParams) {
    switch (p.type) {
      case config::ParamType::kDouble: apply(c, p.key, section->get_double(p.key), {}); break;
      case config::ParamType::kInt: apply(c, p.key, static_cast<double>(section->get_int(p.key)), {}); break;
      case config::ParamType::kString:
      case config::ParamType::kEnum: apply(c, p.key, 0, section->get_string(p.key)); break;
      default: break;
    }
  }
  if (c.device.empty()) {
    return Status(ErrorCode::kConfig, cfg.origin() + ": key 'aravis_camera.device' is empty: give an IPv4 address or device id");
  }
  return c;
}

void AravisCameraDriver::set_error(std::string_view text) {
  std::snprintf(health_.last_error.data(), health_.last_error.size(), "%.*s", static_cast<int>(text.size()), text.data());
}

void AravisCameraDriver::fold_statistics() {
  health_.stream_completed = stats_base_.completed + stats_now_.completed;
  health_.stream_failed = stats_base_.failed + stats_now_.failed;
  health_.stream_underruns = stats_base_.underrun + stats_now_.underrun;
}

Status AravisCameraDriver::configure_locked() {
  if (Status st = api_.open(config_.device); !st) return st;
  auto offered = api_.available_pixel_formats();
  if (!offered) return offered.status();
  auto entry = choose_pixel_format(api_.name(), *format_, *offered);
  if (!entry) return entry.status();
  if (Status st = api_.set_pixel_format(*entry); !st) return st;
  if (Status st = api_.set_exposure_us(config_.exposure_us); !st) return st;
  if (Status st = api_.set_gain_db(config_.gain_db); !st) return st;
  if (Status st = api_.set_trigger(config_.trigger); !st) return st;
  if (config_.trigger == TriggerMode::kFree) {
    if (Status st = api_.set_frame_rate(config_.fps); !st) return st;
  }
  auto s = api_.read_settings();
  if (!s) return s.status();
  if (s->pfnc != format_->pfnc) {
    char code[16];
    std::snprintf(code, sizeof code, "0x%08x", s->pfnc);
    return Status(ErrorCode::kUnsupported, api_.name() + ": PixelFormat reads back as " + s->pixel_format.data() +
                                               " (" + code + ") after selecting " + *entry);
  }
  const std::uint64_t row = static_cast<std::uint64_t>(s->width) * format_->bytes_per_pixel;
  const std::uint64_t image = row * s->height;
  if (image == 0 || s->width > std::numeric_limits<std::uint16_t>::max() ||
      s->height > std::numeric_limits<std::uint16_t>::max() ||
      std::max<std::uint64_t>(image, s->payload_bytes) > msg::IMAGE_MAX_BYTES) {
    return Status(ErrorCode::kCapacity, api_.name() + ": region " + std::to_string(s->width) + "x" +
                                            std::to_string(s->height) + " (payload " + std::to_string(s->payload_bytes) +
                                            " bytes) does not fit msg::Image (" + std::to_string(msg::IMAGE_MAX_BYTES) +
                                            " bytes)");
  }
  // The image's capacity covers a padded payload, so frames never reallocate.
  std::vector<std::uint8_t>& data = msg_.plane().data();
  data.reserve(std::max<std::uint64_t>(image, s->payload_bytes));
  data.resize(image);
  msg_.plane().width_px(static_cast<std::uint16_t>(s->width));
  msg_.plane().height_px(static_cast<std::uint16_t>(s->height));
  msg_.plane().stride_bytes(static_cast<std::uint32_t>(row));
  msg_.plane().exposure_us(static_cast<float>(s->exposure_us));
  msg_.plane().gain_db(static_cast<float>(s->gain));
  exposure_ns_ = s->exposure_us > 0 ? static_cast<std::uint64_t>(std::llround(s->exposure_us * 1000.0)) : 0;
  if (Status st = api_.start_stream(static_cast<std::size_t>(config_.buffers)); !st) return st;
  std::lock_guard lock(health_mu_);
  settings_ = *s;
  return Status::ok();
}

Status AravisCameraDriver::connect() {
  std::lock_guard api_lock(api_mu_);
  streaming_.store(false, std::memory_order_release);
  api_.close();
  Status st = configure_locked();
  if (!st) {
    api_.close();
    return st;
  }
  mapper_.reset();
  mapper_.set_host_offset(static_cast<std::int64_t>(clock_.now_ns()) - static_cast<std::int64_t>(api_.host_time_ns()));
  last_buffer_ns_ = clock_.now_ns();
  trigger_pending_since_ns_.store(0, std::memory_order_release);
  backoff_ms_ = 0;
  stats_now_ = {};
  streaming_.store(true, std::memory_order_release);
  std::lock_guard lock(health_mu_);
  ++health_.connects;
  health_.streaming = true;
  return Status::ok();
}

void AravisCameraDriver::disconnect(std::string_view why) {
  {
    std::lock_guard api_lock(api_mu_);
    streaming_.store(false, std::memory_order_release);
    api_.close();
  }
  backoff_ms_ = backoff_ms_ == 0 ? kBackoffInitialMs : std::min(backoff_ms_ * 2, config_.backoff_max_ms);
  next_attempt_ns_ = clock_.now_ns() + static_cast<TimeNs>(backoff_ms_) * kNsPerMs;
  std::lock_guard lock(health_mu_);
  stats_base_.completed += stats_now_.completed;
  stats_base_.failed += stats_now_.failed;
  stats_base_.underrun += stats_now_.underrun;
  stats_now_ = {};
  fold_statistics();
  health_.streaming = false;
  set_error(why);
}

bool AravisCameraDriver::backoff_wait(int ms) {
  if (ms <= 0) return !stop_.load(std::memory_order_acquire);
  std::unique_lock lock(wait_mu_);
  return !wait_cv_.wait_for(lock, std::chrono::milliseconds(ms), [&] { return stop_.load(std::memory_order_acquire); });
}

void AravisCameraDriver::check_stall(TimeNs now) {
  TimeNs since_ref = last_buffer_ns_;
  if (config_.trigger == TriggerMode::kSoftware) {
    // Idle between triggers is not a stall: time runs from the oldest unanswered trigger.
    const TimeNs t = trigger_pending_since_ns_.load(std::memory_order_acquire);
    if (t == 0) return;
    since_ref = std::max(since_ref, t);
  }
  const TimeNs silent = now > since_ref ? now - since_ref : 0;
  const TimeNs limit = static_cast<TimeNs>(config_.stall_timeout_ms) * kNsPerMs;
  if (silent <= limit) return;
  {
    std::lock_guard lock(health_mu_);
    if (!health_.stalled) {
      health_.stalled = true;
      ++health_.timeouts;
      char text[96];
      std::snprintf(text, sizeof text, "timeout: no frame for %d ms", config_.stall_timeout_ms);
      set_error(text);
    }
  }
  if (silent > limit * kReconnectStalls) {
    char text[96];
    std::snprintf(text, sizeof text, "timeout: no frame for %d ms, reconnecting", config_.stall_timeout_ms * kReconnectStalls);
    disconnect(text);
  }
}

void AravisCameraDriver::handle_frame(const StreamFrame& f, TimeNs now) {
  last_buffer_ns_ = now;
  const StreamStatistics stats = api_.statistics();
  bool ok = f.status == FrameStatus::kOk;
  std::uint32_t stride = 0;
  std::size_t bytes = 0;
  if (ok) {
    stride = f.width * format_->bytes_per_pixel + f.x_padding;
    bytes = static_cast<std::size_t>(stride) * f.height;
    ok = f.pfnc == format_->pfnc && f.width == msg_.plane().width_px() && f.height == msg_.plane().height_px() &&
         f.data != nullptr && f.size >= bytes && bytes <= msg_.plane().data().capacity();
  }
  {
    std::lock_guard lock(health_mu_);
    ++health_.buffers[static_cast<std::size_t>(f.status)];
    stats_now_ = stats;
    fold_statistics();
    if (health_.stalled) {
      health_.stalled = false;
      ++health_.recoveries;
    }
    if (f.status != FrameStatus::kOk) {
      ++health_.incomplete;
      char text[96];
      std::snprintf(text, sizeof text, "buffer %llu dropped: %s", static_cast<unsigned long long>(f.frame_id),
                    frame_status_name(f.status));
      set_error(text);
    } else if (!ok) {
      ++health_.format_mismatches;
      char text[160];
      std::snprintf(text, sizeof text, "buffer %llu dropped: %ux%u pfnc 0x%08x %zu bytes, expected %ux%u pfnc 0x%08x",
                    static_cast<unsigned long long>(f.frame_id), f.width, f.height, f.pfnc, f.size,
                    static_cast<unsigned>(msg_.plane().width_px()), static_cast<unsigned>(msg_.plane().height_px()),
                    format_->pfnc);
      set_error(text);
    }
  }
  trigger_pending_since_ns_.store(0, std::memory_order_release);
  if (!ok) return;

  std::vector<std::uint8_t>& data = msg_.plane().data();
  data.resize(bytes);  // within the capacity reserved at connect
  std::memcpy(data.data(), f.data, bytes);
  msg_.plane().stride_bytes(stride);
  mapper_.set_host_offset(static_cast<std::int64_t>(now) - static_cast<std::int64_t>(api_.host_time_ns()));
  const TimestampMapper::Stamp st = mapper_.stamp(f.device_timestamp_ns, f.system_timestamp_ns, now, exposure_ns_);
  msg_.timestamp_sample(st.sample_ns);
  msg_.timestamp(clock_.now_ns());
  msg_.frame_seq(seq_++);
  meta_.device_frame_id = f.frame_id;
  meta_.device_timestamp_ns = f.device_timestamp_ns;
  meta_.system_timestamp_ns = f.system_timestamp_ns;
  meta_.stamped_from_device = st.from_device;
  {
    std::lock_guard lock(health_mu_);
    ++health_.frames;
    if (!st.from_device) ++health_.fallback_stamps;
    health_.clock_resyncs = mapper_.resyncs();
    health_.clock_offset_ms = static_cast<double>(mapper_.device_offset_ns()) / 1e6;
  }
  if (on_image_) on_image_(msg_, meta_);
}

bool AravisCameraDriver::poll_once(int timeout_ms) {
  if (stop_.load(std::memory_order_acquire)) return false;
  if (!streaming_.load(std::memory_order_acquire)) {
    const TimeNs now = clock_.now_ns();
    if (now < next_attempt_ns_) {
      const TimeNs left_ms = (next_attempt_ns_ - now) / kNsPerMs + 1;
      return backoff_wait(static_cast<int>(std::min<TimeNs>(left_ms, static_cast<TimeNs>(std::max(timeout_ms, 0)))));
    }
    if (Status st = connect(); !st) {
      {
        std::lock_guard lock(health_mu_);
        ++health_.connect_failures;
      }
      disconnect("connect: " + st.message());
    }
    return !stop_.load(std::memory_order_acquire);
  }
  if (api_.device_lost()) {
    {
      std::lock_guard lock(health_mu_);
      ++health_.devices_lost;
    }
    disconnect("device lost: the transport lost contact with the camera");
    backoff_ms_ = 0;
    next_attempt_ns_ = clock_.now_ns();  // try at once; failures back off from there
    return !stop_.load(std::memory_order_acquire);
  }
  StreamFrame f;
  const int wait_ms = std::clamp(timeout_ms, 0, config_.stall_timeout_ms);
  const bool got = api_.pop(f, wait_ms);
  const TimeNs now = clock_.now_ns();
  if (!got) {
    check_stall(now);
    return !stop_.load(std::memory_order_acquire);
  }
  handle_frame(f, now);
  api_.release();
  return !stop_.load(std::memory_order_acquire);
}

void AravisCameraDriver::run() {
  while (poll_once(kPollSliceMs)) {
  }
  stop();
}

void AravisCameraDriver::request_stop() {
  {
    std::lock_guard lock(wait_mu_);
    stop_.store(true, std::memory_order_release);
  }
  wait_cv_.notify_all();
}

void AravisCameraDriver::stop() {
  std::lock_guard api_lock(api_mu_);
  streaming_.store(false, std::memory_order_release);
  api_.close();
  std::lock_guard lock(health_mu_);
  health_.streaming = false;
}

Status AravisCameraDriver::software_trigger() {
  std::lock_guard api_lock(api_mu_);
  if (!streaming_.load(std::memory_order_acquire)) {
    return Status(ErrorCode::kUnavailable, api_.name() + ": not streaming");
  }
  if (config_.trigger != TriggerMode::kSoftware) {
    return Status(ErrorCode::kInvalidArgument, api_.name() + ": trigger is " + trigger_mode_name(config_.trigger) +
                                                   ", not software");
  }
  TimeNs expected = 0;
  trigger_pending_since_ns_.compare_exchange_strong(expected, clock_.now_ns(), std::memory_order_acq_rel);
  return api_.software_trigger();
}

CameraHealth AravisCameraDriver::health() const {
  std::lock_guard lock(health_mu_);
  return health_;
}

CameraSettings AravisCameraDriver::settings() const {
  std::lock_guard lock(health_mu_);
  return settings_;
}

}  // namespace rivermap::drivers::aravis_camera

#include "drivers/aravis_camera/scripted_camera.hpp"

#include <algorithm>
#include <utility>

namespace rivermap::drivers::aravis_camera {

ScriptedCamera::ScriptedCamera(std::string name) : name_(std::move(name)) {}

Status ScriptedCamera::open(const std::string& device) {
  std::lock_guard lock(mu_);
  ++opens_;
  if (failing_opens_ > 0) {
    --failing_opens_;
    return open_failure_;
  }
  name_ = "scripted camera '" + device + "'";
  open_ = true;
  lost_ = false;
  return Status::ok();
}

void ScriptedCamera::close() {
  std::lock_guard lock(mu_);
  open_ = false;
  streaming_ = false;
  holding_ = false;
}

bool ScriptedCamera::is_open() const {
  std::lock_guard lock(mu_);
  return open_;
}

Result<std::vector<std::string>> ScriptedCamera::available_pixel_formats() {
  std::lock_guard lock(mu_);
  if (!open_) return Status(ErrorCode::kUnavailable, name_ + ": not open");
  return offered_;
}

Status ScriptedCamera::set_pixel_format(const std::string& genicam_name) {
  std::lock_guard lock(mu_);
  if (std::find(offered_.begin(), offered_.end(), genicam_name) == offered_.end()) {
    return Status(ErrorCode::kUnsupported, name_ + ": no PixelFormat " + genicam_name);
  }
  pixel_format_ = genicam_name;
  return Status::ok();
}

Status ScriptedCamera::set_exposure_us(double exposure_us) {
  std::lock_guard lock(mu_);
  exposure_us_ = exposure_us;
  return Status::ok();
}

Status ScriptedCamera::set_gain_db(double gain_db) {
  std::lock_guard lock(mu_);
  gain_db_ = gain_db;
  return Status::ok();
}

Status ScriptedCamera::set_frame_rate(double fps) {
  std::lock_guard lock(mu_);
  fps_ = fps;
  return Status::ok();
}

Status ScriptedCamera::set_trigger(TriggerMode mode) {
  std::lock_guard lock(mu_);
  trigger_ = mode;
  return Status::ok();
}

Result<CameraSettings> ScriptedCamera::read_settings() {
  std::lock_guard lock(mu_);
  if (!open_) return Status(ErrorCode::kUnavailable, name_ + ": not open");
  CameraSettings s;
  s.width = width_;
  s.height = height_;
  std::uint32_t bpp = 1;
  for (const PixelFormatInfo& f : kPixelFormats) {
    for (std::string_view n : f.names) {
      if (!n.empty() && n == pixel_format_) {
        s.pfnc = f.pfnc;
        bpp = f.bytes_per_pixel;
      }
    }
  }
  s.payload_bytes = (width_ * bpp + x_padding_) * height_;
  s.exposure_us = exposure_us_;
  s.gain = gain_db_;
  s.frame_rate_hz = fps_;
  s.trigger_on = trigger_ != TriggerMode::kFree;
  const std::size_t n = std::min(pixel_format_.size(), s.pixel_format.size() - 1);
  std::copy_n(pixel_format_.data(), n, s.pixel_format.data());
  return s;
}

Status ScriptedCamera::start_stream(std::size_t buffers) {
  std::lock_guard lock(mu_);
  if (!open_) return Status(ErrorCode::kUnavailable, name_ + ": not open");
  buffers_ = buffers;
  streaming_ = true;
  stats_ = {};
  return Status::ok();
}

void ScriptedCamera::stop_stream() {
  std::lock_guard lock(mu_);
  streaming_ = false;
  holding_ = false;
}

bool ScriptedCamera::pop(StreamFrame& out, int /*timeout_ms*/) {
  std::lock_guard lock(mu_);
  if (!streaming_ || frames_.empty()) return false;
  held_ = std::move(frames_.front());  // moves the pixel vector: no allocation
  frames_.pop_front();
  holding_ = true;
  out = StreamFrame{};
  out.status = held_.status;
  out.frame_id = held_.frame_id;
  out.device_timestamp_ns = held_.device_timestamp_ns;
  out.system_timestamp_ns = held_.system_timestamp_ns;
  if (held_.status == FrameStatus::kOk) {
    out.data = held_.bytes.data();
    out.size = held_.bytes.size();
    out.width = held_.width;
    out.height = held_.height;
    out.x_padding = held_.x_padding;
    out.pfnc = held_.pfnc;
  }
  return true;
}

void ScriptedCamera::release() {
  std::lock_guard lock(mu_);
  holding_ = false;
}

StreamStatistics ScriptedCamera::statistics() const {
  std::lock_guard lock(mu_);
  return stats_;
}

Status ScriptedCamera::software_trigger() {
  std::lock_guard lock(mu_);
  if (!open_) return Status(ErrorCode::kUnavailable, name_ + ": not open");
  ++triggers_;
  return Status::ok();
}

bool ScriptedCamera::device_lost() const {
  std::lock_guard lock(mu_);
  return lost_;
}

std::uint64_t ScriptedCamera::host_time_ns() const {
  std::lock_guard lock(mu_);
  return host_ns_;
}

void ScriptedCamera::set_offered_formats(std::vector<std::string> names) {
  std::lock_guard lock(mu_);
  offered_ = std::move(names);
}

void ScriptedCamera::set_geometry(std::uint32_t width, std::uint32_t height, std::uint32_t x_padding) {
  std::lock_guard lock(mu_);
  width_ = width;
  height_ = height;
  x_padding_ = x_padding;
}

void ScriptedCamera::queue(ScriptedFrame frame) {
  std::lock_guard lock(mu_);
  frames_.push_back(std::move(frame));
}

ScriptedFrame ScriptedCamera::make_frame(std::uint64_t id, std::uint64_t device_ns, std::uint64_t system_ns) const {
  std::lock_guard lock(mu_);
  ScriptedFrame f;
  f.width = width_;
  f.height = height_;
  f.pfnc = kPfncMono8;
  f.frame_id = id;
  f.device_timestamp_ns = device_ns;
  f.system_timestamp_ns = system_ns;
  f.bytes.resize(static_cast<std::size_t>(width_) * height_);
  for (std::uint32_t y = 0; y < height_; ++y) {
    for (std::uint32_t x = 0; x < width_; ++x) {
      f.bytes[static_cast<std::size_t>(y) * width_ + x] = static_cast<std::uint8_t>((x + y + id) % 251);
    }
  }
  return f;
}

void ScriptedCamera::fail_next_opens(int n, Status why) {
  std::lock_guard lock(mu_);
  failing_opens_ = n;
  open_failure_ = std::move(why);
}

void ScriptedCamera::lose_device() {
  std::lock_guard lock(mu_);
  lost_ = true;
}

void ScriptedCamera::set_statistics(const StreamStatistics& s) {
  std::lock_guard lock(mu_);
  stats_ = s;
}

void ScriptedCamera::set_host_time(std::uint64_t ns) {
  std::lock_guard lock(mu_);
  host_ns_ = ns;
}

int ScriptedCamera::opens() const {
  std::lock_guard lock(mu_);
  return opens_;
}

int ScriptedCamera::triggers() const {
  std::lock_guard lock(mu_);
  return triggers_;
}

std::size_t ScriptedCamera::stream_buffers() const {
  std::lock_guard lock(mu_);
  return buffers_;
}

double ScriptedCamera::exposure_us() const {
  std::lock_guard lock(mu_);
  return exposure_us_;
}

double ScriptedCamera::gain_db() const {
  std::lock_guard lock(mu_);
  return gain_db_;
}

double ScriptedCamera::frame_rate() const {
  std::lock_guard lock(mu_);
  return fps_;
}

TriggerMode ScriptedCamera::trigger() const {
  std::lock_guard lock(mu_);
  return trigger_;
}

std::string ScriptedCamera::pixel_format() const {
  std::lock_guard lock(mu_);
  return pixel_format_;
}

bool ScriptedCamera::streaming() const {
  std::lock_guard lock(mu_);
  return streaming_;
}

}  // namespace rivermap::drivers::aravis_camera

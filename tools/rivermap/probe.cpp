#include "tools/rivermap/probe.hpp"

#include "tools/rivermap/device_uri.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <initializer_list>
#include <limits>
#include <memory>
#include <optional>

#include "drivers/aravis_camera/aravis_api.hpp"
#include "drivers/aravis_camera/aravis_camera.hpp"
#include "drivers/gpio_encoder/gpio_encoder_driver.hpp"
#include "drivers/gpio_encoder/line_source.hpp"
#include "drivers/hokuyo/hokuyo_driver.hpp"
#include "drivers/hokuyo/transport.hpp"
#include "drivers/v4l2_camera/v4l2_camera.hpp"
#include "drivers/v4l2_camera/v4l2_device.hpp"
#include "image.h"
#include "idl/topics.hpp"
#include "laser_scan.h"
#include "platform/clock/clock.hpp"
#include "platform/record/recording.hpp"
#include "tools/motor_emulator/motor_line_source.hpp"
#include "encoder.h"

namespace rivermap::cli {

namespace {

constexpr int kPollSliceMs = 50;  // driver poll granularity: the probe checks its deadline this often
constexpr double kNsToS = 1e-9;

std::string json_number(double v) {
  if (!std::isfinite(v)) return "null";
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.4f", v);
  return buf;
}

// Polls a driver until the report holds opt.count messages, the timeout
// passes, or poll returns false (stop requested / poll failed).
template <typename Poll>
void poll_until_done(const ProbeOptions& opt, const ProbeReport& rep, Poll&& poll) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(opt.timeout_s);
  while (rep.messages < static_cast<std::uint64_t>(opt.count) && std::chrono::steady_clock::now() < deadline) {
    if (!poll()) break;
  }
}

// Copies the non-zero counters of a driver's health into the report.
void add_errors(ProbeReport& rep, std::initializer_list<std::pair<const char*, std::uint64_t>> counts) {
  for (const auto& [k, n] : counts) {
    if (n > 0) rep.errors[k] = n;
  }
}

// ---- Hokuyo (SCIP 2.0) ----------------------------------------------------------

Result<ProbeReport> probe_scip(const std::string& uri, const UriParts& parts, const ProbeOptions& opt,
                               record::TopicWriter* writer) {
  using namespace drivers::hokuyo;
  Result<ScipDevice> dev = make_scip_device(uri, parts);
  if (!dev) return dev.status();
  const bool serial = dev->serial;
  std::unique_ptr<Transport>& transport = dev->transport;
  const DriverConfig& cfg = dev->config;
  ProbeReport rep;
  rep.uri = uri;
  rep.kind = "scan";
  const SteadyClock clock(0);
  Status write_error = Status::ok();
  HokuyoDriver driver(cfg, *transport, clock, [&](const msg::LaserScan& s) {
    if (rep.messages >= static_cast<std::uint64_t>(opt.count)) return;
    const auto t = static_cast<std::uint64_t>(s.timestamp_sample());
    float lo = std::numeric_limits<float>::infinity(), hi = 0;
    std::size_t no_echo = 0, invalid = 0;
    for (const float r : s.ranges_m()) {
      if (std::isnan(r)) {
        ++invalid;
      } else if (std::isinf(r)) {
        ++no_echo;
      } else {
        lo = std::min(lo, r);
        hi = std::max(hi, r);
      }
    }
    if (rep.messages == 0) {
      rep.first_t_ns = t;
      rep.first = {{"steps", std::to_string(s.ranges_m().size())},
                   {"range_min_m", json_number(lo)},
                   {"range_max_m", json_number(hi)},
                   {"no_echo", std::to_string(no_echo)},
                   {"invalid", std::to_string(invalid)},
                   {"sensor_time_ms", std::to_string(s.sensor_time_ms())}};
    }
    rep.last_t_ns = t;
    ++rep.messages;
    if (opt.print_messages) {
      std::printf("scan %4llu  t %9.4f s  seq %u  sensor %u ms  %zu steps  %.3f..%.3f m  no echo %zu  invalid %zu\n",
                  static_cast<unsigned long long>(rep.messages), static_cast<double>(t) * kNsToS, s.scan_seq(),
                  s.sensor_time_ms(), s.ranges_m().size(), static_cast<double>(lo), static_cast<double>(hi), no_echo,
                  invalid);
    }
    if (writer != nullptr && write_error) write_error = writer->write(msgs::topic_info(msgs::TopicId::laser_scan), &s);
  });
  if (Status st = driver.connect(); !st) {
    return Status(st.code() == ErrorCode::kInvalidArgument ? ErrorCode::kInvalidArgument : ErrorCode::kUnavailable,
                  "cannot start the Hokuyo at " + transport->name() + ": " + st.message() +
                      (serial ? " (wrong device, wrong baud rate, or not a SCIP 2.0 sensor?)" : ""));
  }
  const DeviceInfo info = driver.device_info();
  rep.device = std::string(info.vendor.data()) + " / " + info.product.data() + ", firmware " + info.firmware.data() +
               ", serial " + info.serial.data();
  poll_until_done(opt, rep, [&] { return driver.poll_once(kPollSliceMs); });
  driver.stop();
  const DriverHealth h = driver.health();
  for (std::size_t k = 0; k < static_cast<std::size_t>(ErrorKind::kCount); ++k) {
    if (h.errors[k] > 0) rep.errors[error_kind_name(static_cast<ErrorKind>(k))] = h.errors[k];
  }
  if (h.connects > 1) rep.errors["reconnects"] = h.connects - 1;
  if (!write_error) return write_error;
  return rep;
}

// ---- cameras ----------------------------------------------------------------------

// Counts an image into the report (and prints and records it).
void take_image(const msg::Image& im, const ProbeOptions& opt, ProbeReport& rep, record::TopicWriter* writer,
                Status& write_error) {
  if (rep.messages >= static_cast<std::uint64_t>(opt.count)) return;
  const auto t = static_cast<std::uint64_t>(im.timestamp_sample());
  const msg::ImagePlane& p = im.plane();
  if (rep.messages == 0) {
    rep.first_t_ns = t;
    rep.first = {{"width", std::to_string(p.width_px())},
                 {"height", std::to_string(p.height_px())},
                 {"encoding", "\"" + std::string(drivers::v4l2_camera::encoding_name(p.encoding())) + "\""},
                 {"stride_bytes", std::to_string(p.stride_bytes())},
                 {"frame_seq", std::to_string(im.frame_seq())}};
  }
  rep.last_t_ns = t;
  ++rep.messages;
  if (opt.print_messages) {
    std::printf("image %4llu  t %9.4f s  seq %u  %ux%u %s  %zu bytes\n", static_cast<unsigned long long>(rep.messages),
                static_cast<double>(t) * kNsToS, im.frame_seq(), p.width_px(), p.height_px(),
                std::string(drivers::v4l2_camera::encoding_name(p.encoding())).c_str(), p.data().size());
  }
  if (writer != nullptr && write_error) write_error = writer->write(msgs::topic_info(msgs::TopicId::camera_image), &im);
}

Result<ProbeReport> probe_v4l2(const std::string& uri, const ProbeOptions& opt, record::TopicWriter* writer) {
  using namespace drivers::v4l2_camera;
  Result<CameraConfig> cfg = parse_uri(uri);
  if (!cfg) return Status(ErrorCode::kInvalidArgument, cfg.status().message());
  ProbeReport rep;
  rep.uri = uri;
  rep.kind = "image";
  const SteadyClock clock(0);
  Status write_error = Status::ok();
  LinuxV4l2Device device;
  V4l2Camera camera(*cfg, device, clock, [&](const msg::Image& im) { take_image(im, opt, rep, writer, write_error); });
  if (Status st = camera.open(); !st) return Status(ErrorCode::kUnavailable, st.message());
  if (Status st = camera.start(); !st) return Status(ErrorCode::kUnavailable, st.message());
  rep.device = describe(camera.format());
  poll_until_done(opt, rep, [&] { return camera.poll_once(kPollSliceMs); });
  camera.stop();
  const CameraHealth h = camera.health();
  add_errors(rep, {
      {"dropped", h.dropped},     {"error_frames", h.error_frames}, {"short_frames", h.short_frames},
      {"timeouts", h.timeouts},   {"restarts", h.restarts},         {"reconnects", h.reconnects},
      {"io_errors", h.io_errors}, {"non_monotonic_stamps", h.non_monotonic_stamps}});
  if (!write_error) return write_error;
  return rep;
}

// aravis://127.0.0.1 or aravis://DEVICE-ID: a GigE / USB3 Vision camera.
Result<ProbeReport> probe_aravis(const std::string& uri, const ProbeOptions& opt, record::TopicWriter* writer) {
  using namespace drivers::aravis_camera;
  Result<CameraConfig> cfg = parse_uri(uri);
  if (!cfg) return Status(ErrorCode::kInvalidArgument, cfg.status().message());
  ProbeReport rep;
  rep.uri = uri;
  rep.kind = "image";
  const SteadyClock clock(0);
  Status write_error = Status::ok();
  // Aravis' in-process fake cameras (device ids Fake_*) need its Fake
  // interface, and only it: no discovery packet leaves the machine.
  if (cfg->device.rfind("Fake", 0) == 0) set_aravis_interfaces({.gige = false, .usb3 = false, .fake = true});
  AravisCameraApi api;
  AravisCameraDriver camera(*cfg, api, clock,
                            [&](const msg::Image& im, const FrameMeta&) { take_image(im, opt, rep, writer, write_error); });
  if (Status st = camera.connect(); !st) return Status(ErrorCode::kUnavailable, st.message());
  const CameraSettings cs = camera.settings();
  rep.device = std::string(cs.vendor.data()) + " " + cs.model.data() + ", serial " + cs.serial.data() + ", " +
               cs.pixel_format.data() + " " + std::to_string(cs.width) + "x" + std::to_string(cs.height);
  poll_until_done(opt, rep, [&] { return camera.poll_once(kPollSliceMs); });
  camera.stop();
  const CameraHealth h = camera.health();
  add_errors(rep, {{"incomplete", h.incomplete},
                                                          {"format_mismatches", h.format_mismatches},
                                                          {"stream_failed", h.stream_failed},
                                                          {"stream_underruns", h.stream_underruns},
                                                          {"timeouts", h.timeouts},
                                                          {"devices_lost", h.devices_lost},
                                                          {"reconnects", h.connects > 1 ? h.connects - 1 : 0}});
  if (!write_error) return write_error;
  return rep;
}

// ---- sweep encoder (GPIO) -----------------------------------------------------------

// gpiod://... on the board's gpiochip, or gpiod+sim://... (the motor emulator).
Result<ProbeReport> probe_gpiod(const std::string& uri, const ProbeOptions& opt, record::TopicWriter* writer) {
  namespace gpio = drivers::gpio_encoder;
  gpio::DriverConfig cfg;
  std::unique_ptr<gpio::LineSource> source;
  if (uri.rfind("gpiod+sim://", 0) == 0) {
    Result<tools::motor_emulator::MotorConfig> mc = tools::motor_emulator::parse_motor_uri(uri);
    if (!mc) return mc.status();
    cfg = tools::motor_emulator::driver_config(*mc);
    source = std::make_unique<tools::motor_emulator::MotorLineSource>(*mc);
  } else {
    Result<gpio::DriverConfig> c = gpio::parse_gpiod_uri(uri);
    if (!c) return Status(ErrorCode::kInvalidArgument, c.status().message());
    cfg = *c;
    source = std::make_unique<gpio::GpiodLineSource>(cfg.chip);
  }
  ProbeReport rep;
  rep.uri = uri;
  rep.kind = "encoder";
  const SteadyClock clock(0);
  Status write_error = Status::ok();
  std::uint64_t sync_pulses = 0;
  gpio::GpioEncoderDriver driver(
      cfg, *source, clock,
      [&](const msg::EncoderAngle& a) {
        if (rep.messages >= static_cast<std::uint64_t>(opt.count)) return;
        const auto t = static_cast<std::uint64_t>(a.timestamp_sample());
        if (rep.messages == 0) {
          rep.first_t_ns = t;
          rep.first = {{"angle_rad", json_number(a.angle_rad())},
                       {"angular_velocity_rad_s", json_number(a.angular_velocity_rad_s())},
                       {"count", std::to_string(a.count())},
                       {"counts_per_rev", std::to_string(a.counts_per_rev())},
                       {"indexed", a.indexed() ? "true" : "false"}};
        }
        rep.last_t_ns = t;
        ++rep.messages;
        if (opt.print_messages) {
          std::printf("angle %4llu  t %9.4f s  %8.4f rad  %8.3f rad/s  count %d  revolutions %u%s\n",
                      static_cast<unsigned long long>(rep.messages), static_cast<double>(t) * kNsToS,
                      static_cast<double>(a.angle_rad()), static_cast<double>(a.angular_velocity_rad_s()), a.count(),
                      a.revolutions(), a.indexed() ? "" : "  (not indexed)");
        }
        if (writer != nullptr && write_error) {
          write_error = writer->write(msgs::topic_info(msgs::TopicId::sweep_encoder), &a);
        }
      },
      [&](const msg::SyncPulse& p) {
        ++sync_pulses;
        if (writer != nullptr && write_error) write_error = writer->write(msgs::topic_info(msgs::TopicId::sync_pulse), &p);
      });
  if (Status st = driver.start(); !st) return Status(ErrorCode::kUnavailable, st.message());
  rep.device = source->name() + ", " + std::to_string(cfg.decoder.counts_per_rev) + " counts/rev";
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(opt.timeout_s);
  Status poll_status;
  while (rep.messages < static_cast<std::uint64_t>(opt.count) && std::chrono::steady_clock::now() < deadline) {
    poll_status = driver.poll_once(kPollSliceMs);
    if (!poll_status) break;
  }
  driver.stop();
  const gpio::DriverHealth h = driver.health();
  add_errors(rep, {{"missed_edges", h.illegal_transitions},
                                                          {"bounces", h.bounces_filtered},
                                                          {"index_errors", h.index_errors},
                                                          {"stalls", h.stalls},
                                                          {"sync_glitches", h.glitches},
                                                          {"source_errors", h.source_errors}});
  if (sync_pulses > 0) rep.first.emplace_back("sync_pulses", std::to_string(sync_pulses));
  if (!poll_status) return Status(ErrorCode::kUnavailable, poll_status.message());
  if (!write_error) return write_error;
  return rep;
}

}  // namespace

Result<ProbeReport> run_probe(const std::string& uri, const ProbeOptions& opt) {
  Result<UriParts> parts = split_uri(uri);
  if (!parts) return parts.status();
  std::unique_ptr<record::TopicWriter> writer;
  if (!opt.out_path.empty()) {
    writer = std::make_unique<record::TopicWriter>();
    if (Status st = writer->open(opt.out_path, mcap::WriterOptions{}); !st) {
      return Status(ErrorCode::kIo, "cannot write " + opt.out_path + ": " + st.message());
    }
  }
  Result<ProbeReport> rep = Status(ErrorCode::kInvalidArgument, uri + ": unknown scheme '" + parts->scheme +
                                                                    "' (scip+serial, scip+tcp, aravis, v4l2, gpiod)");
  if (parts->scheme == "scip+serial" || parts->scheme == "scip+tcp") rep = probe_scip(uri, *parts, opt, writer.get());
  if (parts->scheme == "v4l2") rep = probe_v4l2(uri, opt, writer.get());
  if (parts->scheme == "aravis") rep = probe_aravis(uri, opt, writer.get());
  if (parts->scheme == "gpiod" || parts->scheme == "gpiod+sim") rep = probe_gpiod(uri, opt, writer.get());
  if (writer) {
    if (Status st = writer->close(); !st && rep) return Status(ErrorCode::kIo, "cannot write " + opt.out_path + ": " + st.message());
  }
  return rep;
}

}  // namespace rivermap::cli

#include "tools/rivermap/probe.hpp"

#include "tools/rivermap/device_uri.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <memory>
#include <optional>

#include "drivers/hokuyo/hokuyo_driver.hpp"
#include "drivers/hokuyo/transport.hpp"
#include "idl/topics.hpp"
#include "laser_scan.h"
#include "platform/clock/clock.hpp"
#include "platform/record/recording.hpp"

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
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(opt.timeout_s);
  while (rep.messages < static_cast<std::uint64_t>(opt.count) && std::chrono::steady_clock::now() < deadline) {
    if (!driver.poll_once(kPollSliceMs)) break;
  }
  driver.stop();
  const DriverHealth h = driver.health();
  for (std::size_t k = 0; k < static_cast<std::size_t>(ErrorKind::kCount); ++k) {
    if (h.errors[k] > 0) rep.errors[error_kind_name(static_cast<ErrorKind>(k))] = h.errors[k];
  }
  if (h.connects > 1) rep.errors["reconnects"] = h.connects - 1;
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
  if (writer) {
    if (Status st = writer->close(); !st && rep) return Status(ErrorCode::kIo, "cannot write " + opt.out_path + ": " + st.message());
  }
  return rep;
}

}  // namespace rivermap::cli

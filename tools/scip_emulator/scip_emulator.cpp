#include "tools/scip_emulator/scip_emulator.hpp"

#include "idl/topics.hpp"
#include "laser_scan.h"
#include "platform/record/recording.hpp"

#include <arpa/inet.h>
#include <array>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>
#include <vector>

namespace rivermap::tools::scip_emulator {
namespace scip = drivers::hokuyo::scip;
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kSensorX_m = 0.5, kSensorY_m = 0.25;
constexpr double kHalfX_m = 4.0, kHalfY_m = 3.0;
constexpr std::uint32_t kWindowFirstStep = 1000, kWindowEndStep = 1010;
constexpr std::uint32_t kNoReturnCode = 1;
constexpr std::size_t kMaxPendingBytes = 256 * 1024;  // nobody reading: drop, like a full USB FIFO
constexpr TimeNs kNsPerMs = 1'000'000;
constexpr std::size_t kScanBufferBytes = 16 * 1024;

std::string errno_text(const char* what) { return std::string(what) + ": " + std::strerror(errno); }

void append_reply(std::string& out, std::string_view echo, std::string_view status) {
  std::array<char, 128> buf{};
  scip::ReplyWriter w(buf);
  w.echo(echo);
  w.status(status);
  w.end();
  out.append(w.view());
}

}  // namespace

TimeNs monotonic_ns() {
  timespec ts{};
  ::clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<TimeNs>(ts.tv_sec) * 1'000'000'000ULL + static_cast<TimeNs>(ts.tv_nsec);
}

std::uint32_t room_range_mm(std::uint32_t step) {
  if (step >= kWindowFirstStep && step < kWindowEndStep) return kNoReturnCode;
  const double a = (static_cast<double>(step) - scip::kFrontStep) * 2.0 * kPi / scip::kStepsPerRev;
  const double c = std::cos(a), s = std::sin(a);
  double t = 1e9;
  if (c > 1e-12) t = std::min(t, (kHalfX_m - kSensorX_m) / c);
  if (c < -1e-12) t = std::min(t, (-kHalfX_m - kSensorX_m) / c);
  if (s > 1e-12) t = std::min(t, (kHalfY_m - kSensorY_m) / s);
  if (s < -1e-12) t = std::min(t, (-kHalfY_m - kSensorY_m) / s);
  return static_cast<std::uint32_t>(std::lround(t * 1000.0));
}

std::uint32_t room_intensity(std::uint32_t step) { return 1000 + step; }

// ---- ScipDevice -----------------------------------------------------------------

std::uint32_t range_code_mm(float range_m) {
  if (std::isnan(range_m)) return kOtherErrorCode;
  if (std::isinf(range_m)) return range_m > 0 ? kNoReturnCode : kOtherErrorCode;
  const double mm = std::round(static_cast<double>(range_m) * 1000.0);
  if (mm < scip::kMinValidRangeMm) return kOtherErrorCode;  // too near to measure
  return mm > kMaxRangeCodeMm ? kMaxRangeCodeMm : static_cast<std::uint32_t>(mm);
}

Result<std::shared_ptr<const RecordedScans>> load_recorded_scans(const std::string& mcap_path, std::size_t max_scans) {
  record::McapInput in;
  if (Status st = in.open(mcap_path); !st) return st;
  auto out = std::make_shared<RecordedScans>();
  runtime::InputSource::Item item{};
  msg::LaserScan scan;
  const msgs::TopicCodec& codec = *msgs::topic_info(msgs::TopicId::laser_scan).codec;
  while (out->ranges_mm.size() < max_scans && in.next(item)) {
    if (item.topic != msgs::TopicId::laser_scan) continue;
    if (Status st = codec.deserialize(item.cdr, &scan); !st) return st;
    if (scan.ranges_m().size() != scip::kMaxSteps) {
      return Status(ErrorCode::kInvalidArgument, mcap_path + ": a laser scan has " + std::to_string(scan.ranges_m().size()) +
                                                     " steps, the UTM-30LX " + std::to_string(scip::kMaxSteps));
    }
    auto& r = out->ranges_mm.emplace_back();
    auto& v = out->intensities.emplace_back();
    for (std::size_t i = 0; i < scip::kMaxSteps; ++i) {
      r[i] = range_code_mm(scan.ranges_m()[i]);
      const bool has = i < scan.intensities().size() && std::isfinite(scan.intensities()[i]) && scan.intensities()[i] >= 0;
      v[i] = has ? static_cast<std::uint32_t>(std::lround(scan.intensities()[i])) : 0;
    }
  }
  if (out->ranges_mm.empty()) return Status(ErrorCode::kNotFound, mcap_path + ": no laser scans (rt/sensors/laser_scan)");
  return std::shared_ptr<const RecordedScans>(std::move(out));
}

ScipDevice::ScipDevice(const Faults& faults, TimeNs epoch_ns, std::uint32_t start_time_ms,
                       std::shared_ptr<const RecordedScans> recording)
    : faults_(faults), recording_(std::move(recording)), epoch_ns_(epoch_ns), start_time_ms_(start_time_ms) {}

std::uint32_t ScipDevice::sensor_ms(TimeNs now) const {
  const TimeNs ms = now > epoch_ns_ ? (now - epoch_ns_) / kNsPerMs : 0;
  return static_cast<std::uint32_t>((start_time_ms_ + ms) & scip::kTimestampMask);
}

void ScipDevice::reset_session() {
  streaming_ = false;
  adjust_mode_ = false;
  parser_.reset();
}

void ScipDevice::input(std::string_view bytes, TimeNs now, std::string& out) {
  parser_.feed(bytes, [&](const scip::Line& line) {
    if (!line.text.empty() && !line.overflowed) command(line.text, now, out);
  });
}

void ScipDevice::command(std::string_view line, TimeNs now, std::string& out) {
  const std::size_t semi = line.find(';');
  const std::string_view cmd = line.substr(0, semi);
  std::array<char, 512> buf{};
  scip::ReplyWriter w(buf);
  if (cmd == "SCIP2.0") {
    append_reply(out, line, scip::kStatusUndefinedCommand);  // already in SCIP 2.0
  } else if (cmd == "VV") {
    w.echo(line);
    w.status(scip::kStatusOk);
    w.kv_line("VEND", "Hokuyo Automatic Co.,Ltd.");
    w.kv_line("PROD", "SOKUIKI Sensor TOP-URG UTM-30LX (rivermap scip_emulator)");
    w.kv_line("FIRM", "1.1.3(emulated)");
    w.kv_line("PROT", "SCIP 2.0");
    w.kv_line("SERI", "H0000000");
    w.end();
    out.append(w.view());
  } else if (cmd == "PP") {
    w.echo(line);
    w.status(scip::kStatusOk);
    w.kv_line("MODL", "UTM-30LX");
    w.kv_line("DMIN", "23");
    w.kv_line("DMAX", "60000");
    w.kv_line("ARES", "1440");
    w.kv_line("AMIN", "0");
    w.kv_line("AMAX", "1080");
    w.kv_line("AFRT", "540");
    w.kv_line("SCAN", "2400");
    w.end();
    out.append(w.view());
  } else if (cmd == "II") {
    std::array<char, 4> ts{};
    (void)scip::encode(sensor_ms(now), ts);  // 24-bit by construction
    w.echo(line);
    w.status(scip::kStatusOk);
    w.kv_line("MODL", "UTM-30LX");
    w.kv_line("LASR", streaming_ ? "ON" : "OFF");
    w.kv_line("SCSP", "Initial(2400[rpm])");
    w.kv_line("MESM", "Measuring by Normal Mode");
    w.kv_line("SBPS", "Full Speed");
    w.kv_line("TIME", std::string_view(ts.data(), ts.size()));
    w.kv_line("STAT", "Stable 000 no error.");
    w.end();
    out.append(w.view());
  } else if (cmd == "TM0") {
    append_reply(out, line, adjust_mode_ ? "02" : scip::kStatusOk);
    streaming_ = false;  // adjust mode turns the laser off
    adjust_mode_ = true;
  } else if (cmd == "TM1") {
    if (!adjust_mode_) {
      append_reply(out, line, "04");
      return;
    }
    std::array<char, 4> ts{};
    (void)scip::encode(sensor_ms(now), ts);
    w.echo(line);
    w.status(scip::kStatusOk);
    w.summed_line(std::string_view(ts.data(), ts.size()));
    w.end();
    out.append(w.view());
  } else if (cmd == "TM2") {
    append_reply(out, line, adjust_mode_ ? scip::kStatusOk : "03");
    adjust_mode_ = false;
  } else if (cmd.starts_with("MD") || cmd.starts_with("ME")) {
    const auto req = scip::parse_scan_request(line);
    if (!req) {
      append_reply(out, line, "01");
    } else if (req->end_step > scip::kLastStep) {
      append_reply(out, line, "04");
    } else if (req->end_step < req->start_step) {
      append_reply(out, line, "05");
    } else {
      append_reply(out, line, scip::kStatusOk);
      adjust_mode_ = false;
      streaming_ = true;
      request_ = *req;
      request_tail_ = std::string(line.substr(std::min(line.size(), std::size_t{15})));
      remaining_ = req->scans;
      // The mirror turns regardless of the host: scans start on the 25 ms grid.
      const TimeNs since = now - epoch_ns_;
      next_scan_start_ns_ = epoch_ns_ + (since / kScanPeriodNs + 1) * kScanPeriodNs;
    }
  } else if (cmd == "QT" || cmd == "RS") {
    streaming_ = false;
    adjust_mode_ = false;
    append_reply(out, line, scip::kStatusOk);
  } else if (cmd == "BM") {
    append_reply(out, line, scip::kStatusOk);
  } else {
    append_reply(out, line, scip::kStatusUndefinedCommand);
  }
}

void ScipDevice::tick(TimeNs now, std::string& out) {
  // A scan is sent once the mirror has finished it.
  while (streaming_ && now >= next_scan_start_ns_ + kScanPeriodNs) {
    scan(next_scan_start_ns_, out);
    next_scan_start_ns_ += kScanPeriodNs * (request_.interval + 1);
    if (request_.scans != 0 && --remaining_ == 0) streaming_ = false;
    if (faults_.stall_after_scans != 0 && !stall_done_ && scans_sent_ >= faults_.stall_after_scans) {
      stall_done_ = true;
      stall_until_ns_ = now + static_cast<TimeNs>(faults_.stall_ms) * kNsPerMs;
      // The scans missed while frozen are never sent.
      next_scan_start_ns_ = stall_until_ns_;
      return;
    }
    if (faults_.disconnect_after_scans != 0 && !disconnect_done_ && scans_sent_ >= faults_.disconnect_after_scans) {
      disconnect_done_ = true;
      disconnect_now_ = true;
      return;
    }
  }
}

void ScipDevice::scan(TimeNs start_ns, std::string& out) {
  std::array<std::uint32_t, scip::kMaxSteps> ranges{}, intensities{};
  const std::size_t steps = request_.steps();
  const std::size_t rec = recording_ ? static_cast<std::size_t>(scans_sent_ % recording_->ranges_mm.size()) : 0;
  for (std::size_t i = 0; i < steps; ++i) {
    const auto step = static_cast<std::uint32_t>(request_.start_step + i * request_.cluster);
    if (!recording_) {
      ranges[i] = room_range_mm(step);
      intensities[i] = room_intensity(step);
      continue;
    }
    // A cluster reports its nearest valid range (as the sensor does).
    std::uint32_t best = 0, best_in = 0;
    for (std::uint32_t k = 0; k < std::max<std::uint32_t>(request_.cluster, 1) && step + k <= scip::kLastStep; ++k) {
      const std::uint32_t v = recording_->ranges_mm[rec][step + k];
      const bool valid = v >= scip::kMinValidRangeMm;
      if (best == 0 || (valid && (best < scip::kMinValidRangeMm || v < best))) {
        best = v;
        best_in = recording_->intensities[rec][step + k];
      }
    }
    ranges[i] = best;
    intensities[i] = best_in;
  }
  scip::ScanRequest echo_req = request_;
  echo_req.scans = request_.scans == 0 ? 0 : remaining_ - 1;
  std::array<char, 16> echo{};
  const std::size_t echo_len = scip::format_scan_request(echo_req, echo);
  std::vector<char> buf(kScanBufferBytes);
  scip::ReplyWriter w(buf);
  w.raw(std::string_view(echo.data(), echo_len));
  w.line(request_tail_);
  w.status(scip::kStatusData);
  w.scan_body(sensor_ms(start_ns), std::span(ranges.data(), steps),
              request_.intensity ? std::span<const std::uint32_t>(intensities.data(), steps) : std::span<const std::uint32_t>());
  if (!w.ok()) return;
  std::string reply(w.view());
  ++scans_sent_;

  // Walk the lines: 0 = echo, then summed lines until the empty one.
  std::size_t pos = 0, line_no = 0;
  while (pos < reply.size()) {
    const std::size_t lf = reply.find('\n', pos);
    const std::size_t len = lf - pos;
    if (line_no >= 1 && len >= 2) {
      ++summed_lines_;
      if (faults_.bad_checksum_every_n_lines != 0 && summed_lines_ % faults_.bad_checksum_every_n_lines == 0) {
        char& sum = reply[lf - 1];
        sum = static_cast<char>(sum == 'o' ? '0' : sum + 1);  // a different valid sum char
      }
    }
    // Data lines start at line 3 (after echo, status, timestamp).
    if (faults_.truncate_every_n_scans != 0 && scans_sent_ % faults_.truncate_every_n_scans == 0 &&
        line_no == 2 + kTruncatedDataLines) {
      reply.resize(lf + 1);
      reply.push_back('\n');
      break;
    }
    pos = lf + 1;
    ++line_no;
  }
  out.append(reply);
}

// ---- Emulator ---------------------------------------------------------------------

Result<std::unique_ptr<Emulator>> Emulator::start(const EmulatorConfig& config) {
  std::unique_ptr<Emulator> e(new Emulator());
  e->config_ = config;
  e->start_time_ms_ = config.faults.timestamp_wrap ? static_cast<std::uint32_t>(scip::kTimestampMask + 1 - kWrapLeadMs)
                                                   : config.start_time_ms;
  e->epoch_ns_ = monotonic_ns();
  if (config.pty) {
    const int m = ::posix_openpt(O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
    if (m < 0) return Status(ErrorCode::kIo, errno_text("posix_openpt"));
    e->pty_master_ = m;
    if (::grantpt(m) != 0 || ::unlockpt(m) != 0) return Status(ErrorCode::kIo, errno_text("grantpt/unlockpt"));
    std::array<char, 128> name{};
    if (::ptsname_r(m, name.data(), name.size()) != 0) return Status(ErrorCode::kIo, errno_text("ptsname_r"));
    e->pty_path_ = name.data();
    // Keep one slave fd open so the master never sees EIO between hosts.
    e->pty_keep_slave_ = ::open(name.data(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
    if (e->pty_keep_slave_ < 0) return Status(ErrorCode::kIo, errno_text("open pty slave"));
    termios tio{};
    if (::tcgetattr(e->pty_keep_slave_, &tio) != 0) return Status(ErrorCode::kIo, errno_text("tcgetattr"));
    ::cfmakeraw(&tio);
    if (::tcsetattr(e->pty_keep_slave_, TCSANOW, &tio) != 0) return Status(ErrorCode::kIo, errno_text("tcsetattr"));
  }
  if (config.tcp) {
    const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
    if (fd < 0) return Status(ErrorCode::kIo, errno_text("socket"));
    e->listen_fd_ = fd;
    int one = 1;
    if (::setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one) != 0) return Status(ErrorCode::kIo, errno_text("SO_REUSEADDR"));
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(config.tcp_port);
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);  // never beyond 127.0.0.1
    if (::bind(fd, reinterpret_cast<const sockaddr*>(&addr), sizeof addr) != 0) return Status(ErrorCode::kIo, errno_text("bind"));
    if (::listen(fd, 4) != 0) return Status(ErrorCode::kIo, errno_text("listen"));
    socklen_t len = sizeof addr;
    if (::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len) != 0) return Status(ErrorCode::kIo, errno_text("getsockname"));
    e->tcp_port_ = ntohs(addr.sin_port);
  }
  e->thread_ = std::thread([p = e.get()] { p->loop(); });
  return e;
}

Emulator::~Emulator() {
  stop();
  for (int fd : {pty_master_, pty_keep_slave_, listen_fd_}) {
    if (fd >= 0) ::close(fd);
  }
}

void Emulator::stop() {
  stop_.store(true);
  if (thread_.joinable()) thread_.join();
}

void Emulator::loop() {
  struct Link {
    int fd = -1;
    bool is_tcp = false;
    std::unique_ptr<ScipDevice> dev;
    std::string pending;
    std::uint64_t counted = 0;
  };
  auto make_dev = [&] { return std::make_unique<ScipDevice>(config_.faults, epoch_ns_, start_time_ms_, config_.recording); };
  Link pty{pty_master_, false, make_dev(), {}, 0};
  Link tcp{-1, true, nullptr, {}, 0};
  // Faults fire once per emulator run, so one device serves every TCP client.
  std::unique_ptr<ScipDevice> tcp_dev = make_dev();
  std::array<char, 4096> buf{};

  auto service = [&](Link& l, TimeNs now) {
    if (l.fd < 0 || l.dev->stalled(now)) return;
    for (;;) {
      const ssize_t n = ::read(l.fd, buf.data(), buf.size());
      if (n > 0) {
        l.dev->input(std::string_view(buf.data(), static_cast<std::size_t>(n)), now, l.pending);
        continue;
      }
      if (n == 0 || (n < 0 && errno != EAGAIN && errno != EINTR && l.is_tcp)) {
        // The host went away: the next one starts a new session.
        ::close(l.fd);
        l.fd = -1;
        l.pending.clear();
        l.dev->reset_session();
        return;
      }
      break;
    }
    l.dev->tick(now, l.pending);
    if (l.is_tcp && l.dev->take_disconnect()) {
      ::close(l.fd);
      l.fd = -1;
      l.pending.clear();
      l.dev->reset_session();
      return;
    }
    if (l.pending.size() > kMaxPendingBytes) l.pending.clear();
    while (!l.pending.empty()) {
      const ssize_t w = ::write(l.fd, l.pending.data(), l.pending.size());
      if (w <= 0) break;
      l.pending.erase(0, static_cast<std::size_t>(w));
    }
  };

  while (!stop_.load()) {
    std::array<pollfd, 3> fds{};
    nfds_t nfds = 0;
    if (pty.fd >= 0) fds[nfds++] = {pty.fd, POLLIN, 0};
    if (tcp.fd >= 0) fds[nfds++] = {tcp.fd, POLLIN, 0};
    if (listen_fd_ >= 0 && tcp.fd < 0) fds[nfds++] = {listen_fd_, POLLIN, 0};
    (void)::poll(fds.data(), nfds, 2);  // short: scans are due every 25 ms
    const TimeNs now = monotonic_ns();
    if (listen_fd_ >= 0 && tcp.fd < 0 && !tcp_dev->stalled(now)) {
      const int c = ::accept4(listen_fd_, nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC);
      if (c >= 0) {
        int one = 1;
        (void)::setsockopt(c, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        tcp.fd = c;
        tcp.dev = std::move(tcp_dev);
        tcp.dev->reset_session();
        tcp_dev = nullptr;
        tcp_connections_.fetch_add(1);
      }
    }
    service(pty, now);
    if (tcp.dev) {
      service(tcp, now);
      if (tcp.fd < 0) tcp_dev = std::move(tcp.dev);
    }
    std::uint64_t total = pty.dev->scans_sent();
    total += tcp.dev ? tcp.dev->scans_sent() : tcp_dev->scans_sent();
    scans_sent_.store(total);
  }
  if (tcp.fd >= 0) ::close(tcp.fd);
}

}  // namespace rivermap::tools::scip_emulator

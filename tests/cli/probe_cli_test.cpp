// `rivermap probe` end to end against devices that stand in for hardware: the
// SCIP emulator (in this process, over 127.0.0.1 TCP and a pty), and the bad
// inputs of issue 7: a device that is not there, permission denied, the wrong
// device behind the URI, a baud-rate mismatch (garbled bytes), and a laser
// that stops mid-scan.
#include <arpa/inet.h>
#include <fcntl.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <poll.h>
#include <stdlib.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <string>
#include <thread>

#include "drivers/hokuyo/scip.hpp"
#include "tests/cli/cli_support.hpp"
#include "tools/rivermap/cli.hpp"
#include "tools/scip_emulator/scip_emulator.hpp"

namespace rivermap {
namespace {

namespace emu = tools::scip_emulator;
namespace scip = drivers::hokuyo::scip;
using test::CliRun;

std::string tmpdir() {
  static const std::string dir = test::temp_dir("probe_cli_test");
  return dir;
}

CliRun probe(const std::string& args, bool merge_stderr = true) {
  return test::run_command(RIVERMAP_CLI_PATH " probe " + args, merge_stderr);
}

// The number after "key": in a flat JSON text (-1e30 when absent).
double json_value(const std::string& json, const std::string& key) {
  const std::size_t at = json.find("\"" + key + "\": ");
  if (at == std::string::npos) return -1e30;
  return std::strtod(json.c_str() + at + key.size() + 4, nullptr);
}

std::unique_ptr<emu::Emulator> start_emulator(emu::EmulatorConfig cfg) {
  auto e = emu::Emulator::start(cfg);
  EXPECT_TRUE(e.is_ok()) << e.status().to_string();
  return e.is_ok() ? std::move(e.value()) : nullptr;
}

// The room's nearest and farthest measured ranges: what the first scan must say.
std::pair<double, double> room_extent_m() {
  double lo = 1e9, hi = 0;
  for (std::uint32_t s = 0; s < scip::kMaxSteps; ++s) {
    const std::uint32_t mm = emu::room_range_mm(s);
    if (mm < scip::kMinValidRangeMm) continue;
    lo = std::min(lo, mm / 1000.0);
    hi = std::max(hi, mm / 1000.0);
  }
  return {lo, hi};
}

TEST(ProbeCli, ScipOverTcpReportsScansRateAndTheFirstScan) {
  emu::EmulatorConfig cfg;
  cfg.pty = false;
  cfg.tcp = true;
  auto e = start_emulator(cfg);
  ASSERT_NE(e, nullptr);
  const std::string uri = "scip+tcp://127.0.0.1:" + std::to_string(e->tcp_port());
  const std::string out = tmpdir() + "/probe.mcap";
  const CliRun r = probe(uri + " --count 40 --json --out '" + out + "'", /*merge_stderr=*/false);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("\"kind\": \"scan\""), std::string::npos) << r.out;
  EXPECT_EQ(json_value(r.out, "messages"), 40);
  EXPECT_NEAR(json_value(r.out, "rate_hz"), 40.0, 2.0) << r.out;  // 39 periods of 25 ms, ms-stamped
  EXPECT_EQ(json_value(r.out, "steps"), 1081);
  const auto [lo, hi] = room_extent_m();
  EXPECT_NEAR(json_value(r.out, "range_min_m"), lo, 1e-3) << r.out;
  EXPECT_NEAR(json_value(r.out, "range_max_m"), hi, 1e-3) << r.out;
  EXPECT_EQ(json_value(r.out, "no_echo"), 10) << r.out;  // the room's open window (code 1)
  EXPECT_NE(r.out.find("\"errors\": {}"), std::string::npos) << r.out;
  // The recording holds the 40 scans on the simulator's topic.
  const CliRun info = test::run_command(RIVERMAP_CLI_PATH " info '" + out + "'");
  ASSERT_EQ(info.code, 0) << info.out;
  const std::size_t line = info.out.find("rt/sensors/laser_scan");
  ASSERT_NE(line, std::string::npos) << info.out;
  EXPECT_NE(info.out.substr(line, info.out.find('\n', line) - line).find(" 40 "), std::string::npos) << info.out;
}

TEST(ProbeCli, ScipOverAPtyPrintsOneLinePerScan) {
  auto e = start_emulator(emu::EmulatorConfig{});
  ASSERT_NE(e, nullptr);
  const CliRun r = probe("scip+serial://" + e->pty_path() + " --count 5");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("scan    5  t"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("5 messages"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("H0000000"), std::string::npos) << "the device's serial from II: " << r.out;
}

TEST(ProbeCli, ALaserThatStopsMidScanIsCountedAndTheProbeGoesOn) {
  emu::EmulatorConfig cfg;
  cfg.pty = false;
  cfg.tcp = true;
  cfg.faults.truncate_every_n_scans = 4;
  auto e = start_emulator(cfg);
  ASSERT_NE(e, nullptr);
  const CliRun r = probe("scip+tcp://127.0.0.1:" + std::to_string(e->tcp_port()) + " --count 20 --json", false);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_GE(json_value(r.out, "truncated"), 4) << r.out;
  EXPECT_EQ(json_value(r.out, "messages"), 20);
}

TEST(ProbeCli, ADeviceThatIsNotThereExits5NamingIt) {
  const CliRun r = probe("scip+serial:///dev/ttyNoSuchHokuyo --count 1 --timeout 2");
  EXPECT_EQ(r.code, cli::kExitDevice) << r.out;
  EXPECT_NE(r.out.find("/dev/ttyNoSuchHokuyo"), std::string::npos) << r.out;
  const CliRun t = probe("scip+tcp://127.0.0.1:1 --count 1 --timeout 2");  // nothing listens on port 1
  EXPECT_EQ(t.code, cli::kExitDevice) << t.out;
  EXPECT_NE(t.out.find("127.0.0.1:1"), std::string::npos) << t.out;
}

TEST(ProbeCli, AV4l2NodeThatIsNotThereOrNotACameraExits5) {
  const CliRun r = probe("v4l2:///dev/video99 --count 1 --timeout 2");
  EXPECT_EQ(r.code, cli::kExitDevice) << r.out;
  EXPECT_NE(r.out.find("/dev/video99"), std::string::npos) << r.out;
  const CliRun n = probe("v4l2:///dev/null --count 1 --timeout 2");  // a character device, not V4L2
  EXPECT_EQ(n.code, cli::kExitDevice) << n.out;
  EXPECT_EQ(probe("v4l2:///dev/video0?colour=red").code, cli::kExitUsage);
}

TEST(ProbeCli, TheMotorEmulatorThroughTheEncoderDriver) {
  // 1 rev/s, 1024 counts: an angle every 10 ms of edge time (the driver's default).
  const CliRun r = probe("'gpiod+sim://?a=0&b=1&index=2&laser_sync=3&cpr=1024&rev_hz=1' --count 50 --json", false);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("\"kind\": \"encoder\""), std::string::npos) << r.out;
  EXPECT_EQ(json_value(r.out, "messages"), 50);
  EXPECT_NEAR(json_value(r.out, "rate_hz"), 100.0, 10.0) << r.out;
  EXPECT_EQ(json_value(r.out, "counts_per_rev"), 1024) << r.out;
  EXPECT_NE(r.out.find("\"errors\": {}"), std::string::npos) << r.out;
  // No gpiochip on this machine (or not this one): a clear device error.
  const CliRun c = probe("'gpiod://gpiochip9?a=17&b=18&index=27' --count 1 --timeout 2");
  EXPECT_EQ(c.code, cli::kExitDevice) << c.out;
  EXPECT_NE(c.out.find("gpiochip9"), std::string::npos) << c.out;
  EXPECT_EQ(probe("'gpiod://gpiochip0?a=17&z=3'").code, cli::kExitUsage);
}

TEST(ProbeCli, AravisInProcessFakeCamera) {
  // Aravis' Fake interface, in the probe's own process: 512 x 512 frames at
  // the driver's default 5 Hz, BayerRG8 (the simulator's encoding).
  const CliRun r = probe("aravis://Fake_1 --count 10 --json", false);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("\"kind\": \"image\""), std::string::npos) << r.out;
  EXPECT_EQ(json_value(r.out, "messages"), 10);
  EXPECT_EQ(json_value(r.out, "width"), 512) << r.out;
  EXPECT_EQ(json_value(r.out, "height"), 512) << r.out;
  EXPECT_NE(r.out.find("\"encoding\": \"bayer_rggb8\""), std::string::npos) << r.out;  // aravis_camera's default
  EXPECT_GT(json_value(r.out, "rate_hz"), 1.0) << r.out;
  // A device id that no interface knows (GigE discovery is not reached: Fake ids only here).
  const CliRun n = probe("aravis://Fake_1?pixel_format=bgr8 --count 1 --timeout 3");
  EXPECT_EQ(n.code, cli::kExitDevice) << n.out;  // the fake offers no BGR8: refused with its list
  EXPECT_NE(n.out.find("offers"), std::string::npos) << n.out;
  EXPECT_EQ(probe("aravis://Fake_1?shutter=3").code, cli::kExitUsage);
}

TEST(ProbeCli, PermissionDeniedExits5) {
  // Root opens any file: then the probe runs as nobody (setpriv, util-linux).
  std::string as_user;
  if (::geteuid() == 0) {
    if (std::system("command -v setpriv >/dev/null 2>&1") != 0) GTEST_SKIP() << "root, and no setpriv to drop to nobody";
    as_user = "setpriv --reuid=nobody --regid=nogroup --clear-groups ";
  }
  const std::string dev = tmpdir() + "/ttyLocked";
  const int fd = ::open(dev.c_str(), O_CREAT | O_WRONLY, 0000);
  ASSERT_GE(fd, 0);
  ::close(fd);
  ::chmod(tmpdir().c_str(), 0755);  // nobody may look the file up, not open it
  const CliRun r = test::run_command(as_user + RIVERMAP_CLI_PATH " probe scip+serial://" + dev + " --count 1 --timeout 2");
  EXPECT_EQ(r.code, cli::kExitDevice) << r.out;
  EXPECT_NE(r.out.find("ermission denied"), std::string::npos) << r.out;
}

// A TCP peer that is not a Hokuyo: it answers every request with an HTTP error.
class WrongTcpDevice {
 public:
  WrongTcpDevice() {
    fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    EXPECT_EQ(::bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
    EXPECT_EQ(::listen(fd_, 4), 0);
    socklen_t len = sizeof a;
    ::getsockname(fd_, reinterpret_cast<sockaddr*>(&a), &len);
    port_ = ntohs(a.sin_port);
    thread_ = std::thread([this] { serve(); });
  }
  ~WrongTcpDevice() {
    stop_ = true;
    thread_.join();
    ::close(fd_);
  }
  int port() const { return port_; }

 private:
  void serve() {
    constexpr int kMaxClients = 8;
    for (int served = 0; !stop_ && served < kMaxClients;) {
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, 50) <= 0) continue;
      const int c = ::accept(fd_, nullptr, nullptr);
      if (c < 0) continue;
      ++served;
      char buf[256];
      for (int i = 0; i < 20 && !stop_; ++i) {  // bounded: 20 reads of 50 ms
        pollfd q{c, POLLIN, 0};
        if (::poll(&q, 1, 50) <= 0) continue;
        if (::read(c, buf, sizeof buf) <= 0) break;
        const char reply[] = "HTTP/1.0 400 Bad Request\r\n\r\n";
        if (::write(c, reply, sizeof reply - 1) < 0) break;
      }
      ::close(c);
    }
  }
  int fd_ = -1;
  int port_ = 0;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

TEST(ProbeCli, TheWrongDeviceBehindTheUriExits5) {
  WrongTcpDevice wrong;
  const CliRun r = probe("scip+tcp://127.0.0.1:" + std::to_string(wrong.port()) + " --count 1 --timeout 3");
  EXPECT_EQ(r.code, cli::kExitDevice) << r.out;
  EXPECT_NE(r.out.find("cannot start the Hokuyo"), std::string::npos) << r.out;
}

// A serial line at the wrong baud rate delivers framing garbage: a pty whose
// other end answers every byte with bytes that are no SCIP reply.
TEST(ProbeCli, ABaudRateMismatchExits5AndSaysSo) {
  const int master = ::posix_openpt(O_RDWR | O_NOCTTY);
  ASSERT_GE(master, 0);
  ASSERT_EQ(::grantpt(master), 0);
  ASSERT_EQ(::unlockpt(master), 0);
  const std::string slave = ::ptsname(master);
  std::atomic<bool> stop{false};
  std::thread garble([&] {
    unsigned char buf[256];
    for (int i = 0; i < 400 && !stop; ++i) {  // bounded: 400 x 10 ms
      pollfd p{master, POLLIN, 0};
      if (::poll(&p, 1, 10) <= 0) continue;
      const ssize_t n = ::read(master, buf, sizeof buf);
      if (n <= 0) continue;
      for (ssize_t k = 0; k < n; ++k) buf[k] = static_cast<unsigned char>(0x80 | (buf[k] * 37u));
      if (::write(master, buf, static_cast<std::size_t>(n)) < 0) break;
    }
  });
  const CliRun r = probe("scip+serial://" + slave + "?baud=19200 --count 1 --timeout 3");
  stop = true;
  garble.join();
  ::close(master);
  EXPECT_EQ(r.code, cli::kExitDevice) << r.out;
  EXPECT_NE(r.out.find("baud"), std::string::npos) << r.out;
}

TEST(ProbeCli, BadUrisAndOptionsExit2) {
  EXPECT_EQ(probe("").code, cli::kExitUsage);
  EXPECT_EQ(probe("/dev/ttyACM0").code, cli::kExitUsage);
  EXPECT_EQ(probe("ftp://host").code, cli::kExitUsage);
  EXPECT_EQ(probe("scip+tcp://127.0.0.1").code, cli::kExitUsage);  // no port
  EXPECT_EQ(probe("scip+serial://ttyACM0").code, cli::kExitUsage);  // not a path
  const CliRun k = probe("scip+serial:///dev/ttyACM0?speed=9600");
  EXPECT_EQ(k.code, cli::kExitUsage);
  EXPECT_NE(k.out.find("'speed'"), std::string::npos) << k.out;
  EXPECT_EQ(probe("scip+serial:///dev/ttyACM0?baud=fast").code, cli::kExitUsage);
  EXPECT_EQ(probe("scip+tcp://127.0.0.1:10940 --count 0").code, cli::kExitUsage);
  EXPECT_EQ(probe("scip+tcp://127.0.0.1:10940 --timeout -1").code, cli::kExitUsage);
  EXPECT_EQ(probe("scip+tcp://127.0.0.1:10940 --bogus").code, cli::kExitUsage);
  EXPECT_EQ(probe("--help").code, cli::kExitOk);
}

}  // namespace
}  // namespace rivermap

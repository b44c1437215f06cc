// The driver against Aravis' own fake cameras.
//
// GigE Vision over loopback: each FakeGv test starts `arv-fake-gv-camera-0.8
// -i 127.0.0.1` as a child process (posix_spawnp), waits (bounded) until
// it has bound 127.0.0.1:3956 and answers arv_camera_new("127.0.0.1"), and
// kills it in TearDown. Cameras are opened by address only: Aravis then
// talks unicast to 127.0.0.1 and never broadcasts a discovery (see
// aravis_api.hpp); the fake binds its GVCP socket to 127.0.0.1 and only
// answers. OpensByAddressOverLoopbackOnly checks our sockets afterwards
// (/proc/self/net: every UDP socket bound to 127.0.0.1, every packet socket to
// lo). The one test that opens a device *id* disables the GigE interface
// first, so nothing is sent anywhere.
//
// In-process "Fake" interface: "Fake_1" opened twice gives two independent
// cameras (the GigE fake cannot: two processes cannot share port 3956), which
// is how the stereo pair is tested. The in-process fake ignores triggers: in
// any trigger mode it fires at its fixed 25 Hz "trigger frequency" on the
// realtime clock's 40 ms boundaries, for every camera alike; the stereo test
// uses that as the stand-in for the rig's shared Line0 pulse. The software
// trigger is tested on the GigE fake, which honours it exactly.
//
// Not testable here: a real Line0 pulse (Hardware.* skips without cameras),
// USB3 Vision (no fake exists), packet loss/resend (the GigE fake's
// -r option drops packets at random; the buffer-status counting is covered
// deterministically by aravis_camera_test's scripted camera).
//
// Every loop is bounded in iterations and time.
#include <gtest/gtest.h>

#include <fcntl.h>
#include <net/if.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "drivers/aravis_camera/aravis_api.hpp"
#include "drivers/aravis_camera/aravis_camera.hpp"
#include "drivers/aravis_camera/stereo_pair.hpp"
#include "tests/support/alloc_counter.hpp"
#if defined(RIVERMAP_COUNT_LIBRARY_MALLOC)
#include "drivers/aravis_camera/test/malloc_count.hpp"
#endif

extern char** environ;

namespace rivermap::drivers::aravis_camera {
namespace {

using Clock_ = std::chrono::steady_clock;
using std::chrono::milliseconds;

#if defined(RIVERMAP_SLOW_TESTS)
constexpr double kSlack = 2.5;  // sanitizers and emulation slow everything: timing tolerances widen
#else
constexpr double kSlack = 1.0;
#endif

constexpr const char* kFakeGvBinary = "arv-fake-gv-camera-0.8";
constexpr std::uint16_t kGvcpPort = 3956;
constexpr std::uint32_t kFakeSide = 512;  // the fakes' default region, 512 x 512

double elapsed_ms(Clock_::time_point since) {
  return std::chrono::duration<double, std::milli>(Clock_::now() - since).count();
}

std::string find_in_path(const char* name) {
  const char* path = std::getenv("PATH");
  std::stringstream ss(path ? path : "/usr/bin:/bin");
  std::string dir;
  while (std::getline(ss, dir, ':')) {
    const std::string p = (dir.empty() ? "." : dir) + "/" + name;
    if (::access(p.c_str(), X_OK) == 0) return p;
  }
  return {};
}

// Local addresses ("0100007F:0F74") of the UDP sockets in /proc/<self>/net/udp
// whose inode is in `inodes` (all of them when `inodes` is null).
std::vector<std::string> udp_locals(const std::set<std::string>* inodes) {
  std::vector<std::string> out;
  std::ifstream f("/proc/self/net/udp");
  std::string line;
  std::getline(f, line);  // header
  for (int n = 0; n < 100000 && std::getline(f, line); ++n) {
    std::istringstream ls(line);
    std::string sl, local, remote, st, queues, timer, retr, uid, timeout, inode;
    ls >> sl >> local >> remote >> st >> queues >> timer >> retr >> uid >> timeout >> inode;
    if (inodes == nullptr || inodes->count(inode)) out.push_back(local);
  }
  return out;
}

bool gvcp_port_bound() {
  char want[32];
  std::snprintf(want, sizeof want, "0100007F:%04X", kGvcpPort);
  const auto locals = udp_locals(nullptr);
  return std::find(locals.begin(), locals.end(), std::string(want)) != locals.end();
}

// The sockets of this process: UDP local addresses and packet-socket interfaces.
struct OurSockets {
  std::vector<std::string> udp;
  std::vector<int> packet_ifindex;
};

OurSockets our_sockets() {
  std::set<std::string> inodes;
  std::error_code ec;
  int n = 0;
  for (const auto& e : std::filesystem::directory_iterator("/proc/self/fd", ec)) {
    if (++n > 4096) break;
    const std::string target = std::filesystem::read_symlink(e.path(), ec).string();
    if (target.rfind("socket:[", 0) == 0) inodes.insert(target.substr(8, target.size() - 9));
  }
  OurSockets s;
  s.udp = udp_locals(&inodes);
  std::ifstream f("/proc/self/net/packet");
  std::string line;
  std::getline(f, line);
  for (int k = 0; k < 100000 && std::getline(f, line); ++k) {
    std::istringstream ls(line);
    std::string sk, ref, type, proto, iface, r, rmem, user, inode;
    ls >> sk >> ref >> type >> proto >> iface >> r >> rmem >> user >> inode;
    if (inodes.count(inode)) s.packet_ifindex.push_back(std::atoi(iface.c_str()));
  }
  return s;
}

std::uint64_t realtime_ns() {
  timespec ts{};
  ::clock_gettime(CLOCK_REALTIME, &ts);
  return static_cast<std::uint64_t>(ts.tv_sec) * kNsPerSecond + static_cast<std::uint64_t>(ts.tv_nsec);
}

// The fake's Mono8 test pattern (ArvFakeCamera's diagonal ramp): pixel (x, y)
// of frame `id` is clamp(((x + y + id) mod 255) * scale, 0, 255) truncated,
// scale = 1 + GainRaw + log10(exposure_us / 10000).
std::size_t ramp_errors(const msg::ImagePlane& p, std::uint64_t id, double scale) {
  std::size_t errors = 0;
  for (std::uint32_t y = 0; y < p.height_px(); ++y) {
    for (std::uint32_t x = 0; x < p.width_px(); ++x) {
      double v = static_cast<double>((x + id + y) % 255);
      v *= scale;
      const auto want = static_cast<std::uint8_t>(std::clamp(v, 0.0, 255.0));
      if (p.data()[static_cast<std::size_t>(y) * p.stride_bytes() + x] != want) ++errors;
    }
  }
  return errors;
}

double fake_scale(int gain_raw, double exposure_us) { return 1.0 + gain_raw + std::log10(exposure_us / 10000.0); }

// One frame as the test keeps it (no pixels).
struct Kept {
  std::uint32_t seq = 0;
  TimeNs sample = 0, published = 0;
  FrameMeta meta;
  std::uint16_t width = 0, height = 0;
  msg::PixelEncoding encoding = msg::PIXEL_ENCODING_UNKNOWN;
  std::uint32_t stride = 0;
  std::size_t bytes = 0;
  msg::Frame frame = msg::FRAME_UNKNOWN;
  std::size_t ramp_errors = 0;
  bool tap_equal = false;
  std::int64_t mission_minus_realtime = 0;  // sampled in the callback
  float exposure_us = 0, gain_db = 0;
};

// A CameraApi that forwards to another and keeps a copy of the last popped
// buffer's bytes, so the published image can be compared with the ArvBuffer.
class TapApi final : public CameraApi {
 public:
  explicit TapApi(CameraApi& inner) : inner_(inner) { copy_.reserve(3u * kFakeSide * kFakeSide); }
  Status open(const std::string& d) override { return inner_.open(d); }
  void close() override { inner_.close(); }
  bool is_open() const override { return inner_.is_open(); }
  Result<std::vector<std::string>> available_pixel_formats() override { return inner_.available_pixel_formats(); }
  Status set_pixel_format(const std::string& n) override { return inner_.set_pixel_format(n); }
  Status set_exposure_us(double v) override { return inner_.set_exposure_us(v); }
  Status set_gain_db(double v) override { return inner_.set_gain_db(v); }
  Status set_frame_rate(double v) override { return inner_.set_frame_rate(v); }
  Status set_trigger(TriggerMode m) override { return inner_.set_trigger(m); }
  Result<CameraSettings> read_settings() override { return inner_.read_settings(); }
  Status start_stream(std::size_t n) override { return inner_.start_stream(n); }
  void stop_stream() override { inner_.stop_stream(); }
  bool pop(StreamFrame& out, int timeout_ms) override {
    if (!inner_.pop(out, timeout_ms)) return false;
    copy_.assign(out.data, out.data + (out.data ? out.size : 0));
    return true;
  }
  void release() override { inner_.release(); }
  StreamStatistics statistics() const override { return inner_.statistics(); }
  Status software_trigger() override { return inner_.software_trigger(); }
  bool device_lost() const override { return inner_.device_lost(); }
  std::uint64_t host_time_ns() const override { return inner_.host_time_ns(); }
  const std::string& name() const override { return inner_.name(); }
  const std::vector<std::uint8_t>& copy() const { return copy_; }

 private:
  CameraApi& inner_;
  std::vector<std::uint8_t> copy_;
};

// A driver on the test's thread and what it published.
class Rig {
 public:
  explicit Rig(const CameraConfig& c, double ramp_scale = 0, bool tap = false)
      : tap_(api_), ramp_scale_(ramp_scale), use_tap_(tap) {
    kept.reserve(kMaxKept);
    driver = std::make_unique<AravisCameraDriver>(c, use_tap_ ? static_cast<CameraApi&>(tap_) : api_, clock,
                                                  [this](const msg::Image& img, const FrameMeta& m) { on_image(img, m); });
  }
  ~Rig() { driver.reset(); }  // before the api it uses
  // Polls until `n` frames were kept or `ms` elapsed.
  bool frames(std::size_t n, double ms) {
    const auto t0 = Clock_::now();
    for (int i = 0; i < 100000 && kept.size() < n && elapsed_ms(t0) < ms; ++i) driver->poll_once(20);
    return kept.size() >= n;
  }
  // Polls for `ms`.
  void poll_for(double ms) {
    const auto t0 = Clock_::now();
    for (int i = 0; i < 100000 && elapsed_ms(t0) < ms; ++i) driver->poll_once(10);
  }
  template <class Pred>
  bool poll_until(double ms, Pred pred) {
    const auto t0 = Clock_::now();
    for (int i = 0; i < 100000 && !pred() && elapsed_ms(t0) < ms; ++i) driver->poll_once(20);
    return pred();
  }

  static constexpr std::size_t kMaxKept = 2000;
  SteadyClock clock;
  std::vector<Kept> kept;
  std::unique_ptr<AravisCameraDriver> driver;

 private:
  void on_image(const msg::Image& img, const FrameMeta& m) {
    if (kept.size() >= kMaxKept) return;
    Kept k;
    k.seq = img.frame_seq();
    k.sample = img.timestamp_sample();
    k.published = img.timestamp();
    k.meta = m;
    k.width = img.plane().width_px();
    k.height = img.plane().height_px();
    k.encoding = img.plane().encoding();
    k.stride = img.plane().stride_bytes();
    k.bytes = img.plane().data().size();
    k.frame = img.camera_frame();
    k.exposure_us = img.plane().exposure_us();
    k.gain_db = img.plane().gain_db();
    if (ramp_scale_ > 0) k.ramp_errors = ramp_errors(img.plane(), m.device_frame_id, ramp_scale_);
    if (use_tap_) {
      k.tap_equal = tap_.copy().size() >= k.bytes && std::memcmp(tap_.copy().data(), img.plane().data().data(), k.bytes) == 0;
    }
    k.mission_minus_realtime = static_cast<std::int64_t>(clock.now_ns()) - static_cast<std::int64_t>(realtime_ns());
    kept.push_back(k);
  }

  AravisCameraApi api_;
  TapApi tap_;
  double ramp_scale_;
  bool use_tap_;
};

// The GigE fake by address: mono8, 20 Hz, exposure 10000 us, GainRaw 0 (the
// ramp's scale is then exactly 1), with `query` on top.
CameraConfig gv_config(std::string_view query = "") {
  CameraConfig base;
  base.encoding = msg::PIXEL_ENCODING_MONO8;
  base.fps = 20;
  base.exposure_us = 10000;
  base.gain_db = 0;
  auto c = parse_uri("aravis://127.0.0.1?" + std::string(query), base);
  EXPECT_TRUE(c) << c.status().to_string();
  return c ? *c : base;
}

// ---- the GigE fake as a child process ---------------------------------------------

class FakeGvProcess {
 public:
  ~FakeGvProcess() { kill_now(); }
  // Spawns the fake and waits until 127.0.0.1:3956 is bound (<= 3 s).
  Status spawn() {
    const std::string bin = find_in_path(kFakeGvBinary);
    if (bin.empty()) return Status(ErrorCode::kNotFound, std::string(kFakeGvBinary) + " not in PATH");
    if (gvcp_port_bound()) {
      return Status(ErrorCode::kUnavailable, "127.0.0.1:3956 is already bound (a stale arv-fake-gv-camera?)");
    }
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addopen(&fa, 1, "/dev/null", O_WRONLY, 0);
    posix_spawn_file_actions_addopen(&fa, 2, "/dev/null", O_WRONLY, 0);
    char a0[] = "arv-fake-gv-camera-0.8", a1[] = "-i", a2[] = "127.0.0.1";
    char* argv[] = {a0, a1, a2, nullptr};
    const int rc = posix_spawn(&pid_, bin.c_str(), &fa, nullptr, argv, environ);
    posix_spawn_file_actions_destroy(&fa);
    if (rc != 0) {
      pid_ = -1;
      return Status(ErrorCode::kIo, std::string("posix_spawn ") + bin + ": " + std::strerror(rc));
    }
    for (int i = 0; i < 150; ++i) {
      if (gvcp_port_bound()) return Status::ok();
      int st = 0;
      if (::waitpid(pid_, &st, WNOHANG) == pid_) {
        pid_ = -1;
        return Status(ErrorCode::kUnavailable, std::string(kFakeGvBinary) + " exited at start");
      }
      std::this_thread::sleep_for(milliseconds(20));
    }
    return Status(ErrorCode::kTimeout, std::string(kFakeGvBinary) + " did not bind 127.0.0.1:3956 within 3 s");
  }
  // Waits until arv_camera_new("127.0.0.1") succeeds: at most 4 tries, 15 s.
  Status wait_answering() {
    const auto t0 = Clock_::now();
    Status last(ErrorCode::kTimeout, "not tried");
    for (int attempt = 0; attempt < 4 && elapsed_ms(t0) < 15000; ++attempt) {
      AravisCameraApi probe;
      last = probe.open("127.0.0.1");
      probe.close();
      if (last) return last;
      std::this_thread::sleep_for(milliseconds(100));
    }
    return last;
  }
  void kill_now() {
    if (pid_ <= 0) return;
    ::kill(pid_, SIGKILL);
    int st = 0;
    ::waitpid(pid_, &st, 0);
    pid_ = -1;
  }
  bool running() const { return pid_ > 0; }

 private:
  pid_t pid_ = -1;
};

class FakeGv : public ::testing::Test {
 protected:
  void SetUp() override {
    if (find_in_path(kFakeGvBinary).empty()) GTEST_SKIP() << kFakeGvBinary << " is not installed (Debian: aravis-tools)";
    set_aravis_interfaces({.gige = true, .usb3 = false, .fake = false});
    const auto t0 = Clock_::now();
    Status st = fake.spawn();
    if (st) st = fake.wait_answering();
    ASSERT_TRUE(st.is_ok()) << st.to_string();
    std::printf("[ info ] fake GigE camera up and answering in %.0f ms\n", elapsed_ms(t0));
  }
  void TearDown() override {
    fake.kill_now();
    set_aravis_interfaces({});
  }
  FakeGvProcess fake;
};

TEST_F(FakeGv, OpensByAddressOverLoopbackOnly) {
  Rig rig(gv_config());
  ASSERT_TRUE(rig.driver->connect().is_ok());
  const CameraSettings s = rig.driver->settings();
  EXPECT_STREQ(s.vendor.data(), "Aravis");
  EXPECT_STREQ(s.model.data(), "Fake");
  EXPECT_STREQ(s.serial.data(), "GV01");
  EXPECT_STREQ(s.pixel_format.data(), "Mono8");
  EXPECT_EQ(s.width, kFakeSide);
  EXPECT_EQ(s.height, kFakeSide);
  EXPECT_EQ(s.payload_bytes, kFakeSide * kFakeSide);
  ASSERT_TRUE(rig.frames(3, 5000 * kSlack));

  const OurSockets sockets = our_sockets();
  EXPECT_FALSE(sockets.udp.empty());
  for (const std::string& local : sockets.udp) {
    EXPECT_EQ(local.substr(0, 9), "0100007F:") << "a UDP socket not bound to 127.0.0.1: " << local;
  }
  const int lo = static_cast<int>(if_nametoindex("lo"));
  for (int ifindex : sockets.packet_ifindex) EXPECT_EQ(ifindex, lo) << "a packet socket on another interface";
  std::printf("[ info ] our sockets: %zu UDP (all 127.0.0.1), %zu packet (all on lo)\n", sockets.udp.size(),
              sockets.packet_ifindex.size());
}

TEST_F(FakeGv, FramesArriveAtTheConfiguredRate) {
  Rig rig(gv_config());
  ASSERT_TRUE(rig.driver->connect().is_ok());
  ASSERT_TRUE(rig.frames(1, 5000 * kSlack)) << rig.driver->health().last_error_text();
  const std::size_t first = rig.kept.size();
  constexpr double kWindowMs = 2000;
  rig.poll_for(kWindowMs);
  const std::size_t n = rig.kept.size() - first;
  const double expected = 20.0 * kWindowMs / 1000.0;  // 40
  const double tolerance = std::max(2.0, 0.10 * kSlack * expected);
  const CameraHealth h = rig.driver->health();
  std::printf("[ info ] %zu frames in %.0f ms; buffers: ok %llu, missing packets %llu, timeout %llu; stream "
              "completed %llu failed %llu underruns %llu\n", n, kWindowMs,
              static_cast<unsigned long long>(h.count(FrameStatus::kOk)),
              static_cast<unsigned long long>(h.count(FrameStatus::kMissingPackets)),
              static_cast<unsigned long long>(h.count(FrameStatus::kTimeout)),
              static_cast<unsigned long long>(h.stream_completed), static_cast<unsigned long long>(h.stream_failed),
              static_cast<unsigned long long>(h.stream_underruns));
  EXPECT_NEAR(static_cast<double>(n), expected, tolerance) << "frames in " << kWindowMs << " ms";
  ASSERT_GE(rig.kept.size(), 10u);
  const Kept& a = rig.kept[first];
  const Kept& b = rig.kept.back();
  const double rate = static_cast<double>(b.seq - a.seq) / (static_cast<double>(b.sample - a.sample) / 1e9);
  // The fake's frame clock is a GLib timer on a loaded two-core machine: the
  // same 10 % as the count (a fresh-clone CI saw 18.99 Hz beside other tests).
  EXPECT_NEAR(rate, 20.0, 20.0 * 0.10 * kSlack) << "rate from the stamps";
  for (const Kept& k : rig.kept) {
    EXPECT_EQ(k.width, kFakeSide);
    EXPECT_EQ(k.height, kFakeSide);
    EXPECT_EQ(k.encoding, msg::PIXEL_ENCODING_MONO8);
    EXPECT_EQ(k.stride, kFakeSide);
    EXPECT_EQ(k.bytes, static_cast<std::size_t>(kFakeSide) * kFakeSide);
    EXPECT_EQ(k.frame, msg::FRAME_CAMERA_LEFT);
  }
  for (std::size_t i = 1; i < rig.kept.size(); ++i) EXPECT_EQ(rig.kept[i].seq, rig.kept[i - 1].seq + 1);
  std::printf("[ info ] expected %.0f +- %.0f frames; rate from stamps %.3f Hz\n", expected, tolerance, rate);
  RecordProperty("frames_in_2s", static_cast<int>(n));
  RecordProperty("rate_hz", std::to_string(rate));
}

TEST_F(FakeGv, PixelsAreTheFakePatternAndTheBufferBytes) {
  {
    Rig rig(gv_config(), fake_scale(0, 10000), /*tap=*/true);
    ASSERT_TRUE(rig.driver->connect().is_ok());
    ASSERT_TRUE(rig.frames(5, 5000 * kSlack)) << rig.driver->health().last_error_text();
    for (const Kept& k : rig.kept) {
      EXPECT_TRUE(k.tap_equal) << "frame " << k.meta.device_frame_id << " differs from its ArvBuffer";
      EXPECT_EQ(k.ramp_errors, 0u) << "frame " << k.meta.device_frame_id;
    }
    std::printf("[ info ] frames %llu..%llu: every byte equals the ArvBuffer and the ramp (x + y + id) %% 255\n",
                static_cast<unsigned long long>(rig.kept.front().meta.device_frame_id),
                static_cast<unsigned long long>(rig.kept.back().meta.device_frame_id));
  }
  // GainRaw 1 doubles the ramp (and saturates it): the setting reached the camera.
  Rig rig(gv_config("gain_db=1"), fake_scale(1, 10000));
  ASSERT_TRUE(rig.driver->connect().is_ok());
  ASSERT_TRUE(rig.frames(2, 5000 * kSlack));
  for (const Kept& k : rig.kept) EXPECT_EQ(k.ramp_errors, 0u) << "frame " << k.meta.device_frame_id;
}

TEST_F(FakeGv, ExposureGainAndFrameRateReadBack) {
  Rig rig(gv_config("exposure_us=5000&gain_db=3&fps=20"), fake_scale(3, 5000));
  ASSERT_TRUE(rig.driver->connect().is_ok());
  const CameraSettings s = rig.driver->settings();
  EXPECT_DOUBLE_EQ(s.exposure_us, 5000);
  EXPECT_DOUBLE_EQ(s.gain, 3);
  EXPECT_NEAR(s.frame_rate_hz, 20, 1e-9);
  EXPECT_FALSE(s.trigger_on);
  ASSERT_TRUE(rig.frames(2, 5000 * kSlack));
  for (const Kept& k : rig.kept) {
    EXPECT_FLOAT_EQ(k.exposure_us, 5000.0f);
    EXPECT_FLOAT_EQ(k.gain_db, 3.0f);
    EXPECT_EQ(k.ramp_errors, 0u) << "scale 4 + log10(0.5): frame " << k.meta.device_frame_id;
  }
}

TEST_F(FakeGv, EveryEncodingTheFakeOffersAndARefusalThatListsThem) {
  struct Want {
    const char* name;
    msg::PixelEncoding encoding;
    std::uint32_t stride;
  };
  for (const Want& w : {Want{"mono16", msg::PIXEL_ENCODING_MONO16, 2 * kFakeSide},
                        Want{"rgb8", msg::PIXEL_ENCODING_RGB8, 3 * kFakeSide},
                        Want{"bayer_rggb8", msg::PIXEL_ENCODING_BAYER_RGGB8, kFakeSide}}) {
    Rig rig(gv_config(std::string("pixel_format=") + w.name));
    ASSERT_TRUE(rig.driver->connect().is_ok()) << w.name;
    ASSERT_TRUE(rig.frames(1, 5000 * kSlack)) << w.name << ": " << rig.driver->health().last_error_text();
    EXPECT_EQ(rig.kept[0].encoding, w.encoding) << w.name;
    EXPECT_EQ(rig.kept[0].stride, w.stride) << w.name;
    EXPECT_EQ(rig.kept[0].bytes, static_cast<std::size_t>(w.stride) * kFakeSide) << w.name;
  }
  Rig rig(gv_config("pixel_format=bgr8"));
  const Status st = rig.driver->connect();
  ASSERT_FALSE(st);
  EXPECT_EQ(st.code(), ErrorCode::kUnsupported);
  for (const char* part : {"'bgr8' needs BGR8 or BGR8Packed", "it offers:", "Mono8", "BayerRG8", "RGB8", "Mono16",
                           "bayer_rggb8 (BayerRG8)"}) {
    EXPECT_NE(st.message().find(part), std::string::npos) << part << " not in: " << st.message();
  }
  std::printf("[ info ] %s\n", st.to_string().c_str());
}

TEST_F(FakeGv, SoftwareTriggerGivesExactlyOneFramePerTrigger) {
  Rig rig(gv_config("trigger=software"));
  ASSERT_TRUE(rig.driver->connect().is_ok());
  const CameraSettings s = rig.driver->settings();
  EXPECT_TRUE(s.trigger_on);
  EXPECT_STREQ(s.trigger_source.data(), "Software");
  rig.poll_for(300);
  EXPECT_EQ(rig.kept.size(), 0u) << "frames without a trigger";
  constexpr std::size_t kTriggers = 5;
  for (std::size_t t = 0; t < kTriggers; ++t) {
    ASSERT_TRUE(rig.driver->software_trigger().is_ok());
    const auto t0 = Clock_::now();
    ASSERT_TRUE(rig.frames(t + 1, 3000 * kSlack)) << "no frame for trigger " << t;
    const double latency = elapsed_ms(t0);
    rig.poll_for(200);
    EXPECT_EQ(rig.kept.size(), t + 1) << "trigger " << t << " gave more than one frame";
    std::printf("[ info ] trigger %zu -> 1 frame after %.0f ms\n", t, latency);
  }
  const CameraHealth h = rig.driver->health();
  EXPECT_EQ(h.frames, kTriggers);
  EXPECT_FALSE(h.stalled);
  EXPECT_EQ(h.timeouts, 0u);
}

TEST_F(FakeGv, Line0WithoutPulsesIsATimeoutFault) {
  Rig rig(gv_config("trigger=line0&stall_timeout_ms=200"));
  ASSERT_TRUE(rig.driver->connect().is_ok());
  const CameraSettings s = rig.driver->settings();
  EXPECT_TRUE(s.trigger_on);
  EXPECT_STREQ(s.trigger_source.data(), "Line0");
  // The fake has no Line0 input: no frames, and the driver says so.
  EXPECT_TRUE(rig.poll_until(500 * kSlack, [&] { return rig.driver->health().stalled; }));
  const CameraHealth h = rig.driver->health();
  EXPECT_EQ(rig.kept.size(), 0u);
  EXPECT_EQ(h.timeouts, 1u);
  EXPECT_NE(std::string(h.last_error_text()).find("timeout: no frame for 200 ms"), std::string::npos) << h.last_error_text();
}

TEST_F(FakeGv, KilledMidStreamGivesATimeoutFaultThenRecovers) {
  Rig rig(gv_config("stall_timeout_ms=300"));
  ASSERT_TRUE(rig.driver->connect().is_ok());
  ASSERT_TRUE(rig.frames(5, 5000 * kSlack));
  const std::size_t before = rig.kept.size();
  fake.kill_now();
  const auto t_kill = Clock_::now();
  ASSERT_TRUE(rig.poll_until(3000 * kSlack, [&] { return rig.driver->health().stalled; }));
  const double fault_ms = elapsed_ms(t_kill);
  CameraHealth h = rig.driver->health();
  EXPECT_GE(h.timeouts, 1u);
  EXPECT_NE(std::string(h.last_error_text()).find("timeout"), std::string::npos) << h.last_error_text();
  EXPECT_LE(rig.kept.size(), before + 1);
  EXPECT_GE(fault_ms, 250.0);  // not before the stall timeout (a frame may have been in flight)
  EXPECT_LE(fault_ms, 300.0 + 1000.0 * kSlack);
  std::printf("[ info ] timeout fault %.0f ms after the kill (stall_timeout_ms 300)\n", fault_ms);
  rig.poll_for(100);  // still polling, nothing to crash on

  // The camera comes back: the driver reopens it (after 3 stall timeouts of
  // silence, or when the heartbeat reports it lost) and streams again.
  ASSERT_TRUE(fake.spawn().is_ok());
  const auto t_back = Clock_::now();
  const std::size_t at_restart = rig.kept.size();
  EXPECT_TRUE(rig.poll_until(60000, [&] { return rig.kept.size() >= at_restart + 5; }))
      << rig.driver->health().last_error_text();
  const double recover_ms = elapsed_ms(t_back);
  h = rig.driver->health();
  EXPECT_FALSE(h.stalled);
  EXPECT_GE(h.connects, 2u);
  EXPECT_GE(h.recoveries, 1u);
  EXPECT_TRUE(h.streaming);
  std::printf("[ info ] streaming again %.0f ms after the restart: connects %llu, connect failures %llu, lost %llu\n",
              recover_ms, static_cast<unsigned long long>(h.connects),
              static_cast<unsigned long long>(h.connect_failures), static_cast<unsigned long long>(h.devices_lost));
  RecordProperty("fault_ms", std::to_string(fault_ms));
  RecordProperty("recover_ms", std::to_string(recover_ms));
}

TEST_F(FakeGv, DeviceTimestampsGiveMidExposureOnTheMissionClock) {
  Rig rig(gv_config());
  ASSERT_TRUE(rig.driver->connect().is_ok());
  ASSERT_TRUE(rig.frames(25, 8000 * kSlack));
  const TimeNs half_exposure = 5 * kNsPerMs;
  double worst_vs_arrival_ms = 0, worst_step_ms = 0;
  int steps_down = 0, steps_up = 0;
  for (std::size_t i = 0; i < rig.kept.size(); ++i) {
    const Kept& k = rig.kept[i];
    EXPECT_TRUE(k.meta.stamped_from_device);
    EXPECT_NE(k.meta.device_timestamp_ns, 0u);
    EXPECT_LT(k.sample, k.published);
    EXPECT_LT(k.published - k.sample, 200 * kNsPerMs * static_cast<TimeNs>(kSlack));
    // The fallback's estimate from this frame's own arrival.
    const double arrival_est = static_cast<double>(static_cast<std::int64_t>(k.meta.system_timestamp_ns) +
                                                   k.mission_minus_realtime - static_cast<std::int64_t>(half_exposure));
    worst_vs_arrival_ms = std::max(worst_vs_arrival_ms, std::fabs(static_cast<double>(k.sample) - arrival_est) / 1e6);
    // After the start frames, stamps step exactly as the camera's clock does,
    // except where a frame faster than any before lowers the offset (within
    // a window the offset never rises).
    if (i > static_cast<std::size_t>(TimestampMapper::kStartFrames)) {
      const Kept& p = rig.kept[i - 1];
      // In integers: ns since 1970 do not fit a double exactly.
      const std::int64_t d_stamp = static_cast<std::int64_t>(k.sample - p.sample);
      const std::int64_t d_device = static_cast<std::int64_t>(k.meta.device_timestamp_ns - p.meta.device_timestamp_ns);
      const std::int64_t step = d_stamp - d_device;
      if (step < 0) ++steps_down;
      if (step > 0) ++steps_up;
      worst_step_ms = std::max(worst_step_ms, std::fabs(static_cast<double>(step)) / 1e6);
    }
  }
  // The arrival model agrees within the arrival jitter (a few ms on a quiet
  // machine, tens under load), which the device stamps do not carry.
  EXPECT_LT(worst_vs_arrival_ms, 50.0 * kSlack);
  EXPECT_EQ(steps_up, 0);
  EXPECT_LT(worst_step_ms, 10.0 * kSlack);
  // Over the camera's frame ids (a frame lost under load still took its 50 ms).
  const Kept& a = rig.kept[TimestampMapper::kStartFrames + 1];
  const Kept& b = rig.kept.back();
  const double frames = static_cast<double>(b.meta.device_frame_id - a.meta.device_frame_id);
  const double period_ms = static_cast<double>(b.sample - a.sample) / 1e6 / frames;
  const double device_period_ms =
      static_cast<double>(b.meta.device_timestamp_ns - a.meta.device_timestamp_ns) / 1e6 / frames;
  // The stamps carry the camera clock's period: they differ from it only by
  // the offset's lowerings, each at most worst_step_ms.
  EXPECT_LE(std::fabs(period_ms - device_period_ms) * frames, steps_down * worst_step_ms + 1e-6);
  // And that is the 50 ms it was set to. A starved fake camera makes its
  // frames late, never early (a fresh-clone CI run beside other tests saw
  // 56.67 ms), so only the lower side is tight.
  EXPECT_GE(period_ms, 50.0 - 1.0 * kSlack);
  EXPECT_LE(period_ms, 50.0 * 1.25 * kSlack);
  const CameraHealth h = rig.driver->health();
  EXPECT_EQ(h.fallback_stamps, 0u);
  std::printf("[ info ] stamps vs arrival model: worst %.3f ms; offset lowered %d times (largest %.3f ms); mean "
              "period %.3f ms\n", worst_vs_arrival_ms, steps_down, worst_step_ms, period_ms);
}

#if defined(RIVERMAP_COUNT_LIBRARY_MALLOC)
// What Aravis 0.8.26 / GLib 2.74 allocate per frame (malloc-family calls
// after warm-up, 512x512 Mono8 at 20 Hz over loopback), measured by this
// test and pinned so that a change shows up:
// - on the polling thread (arv_stream_timeout_pop_buffer +
//   arv_stream_push_buffer): 0.00 (GLib's queue nodes come from GSlice's
//   per-thread magazines, not malloc);
// - process-wide: 2.05 = 2 per frame on Aravis' GigE stream thread
//   (g_malloc0 of the frame record, 88 B, and of its packet table, 3120 B:
//   one 24 B entry per GVSP packet), seen with gdb on the same fake, plus
//   about 1 per second from the GigE heartbeat thread.
// The flight path is therefore not allocation-free inside Aravis; rivermap's
// own code is (the AllocationScope count, asserted 0).
constexpr double kAravisPollingThreadMallocsPerFrame = 0.1;
constexpr double kAravisProcessMallocsPerFrame = 2.2;
#endif

TEST_F(FakeGv, SteadyStateLoopAllocatesNothingInRivermap) {
  Rig rig(gv_config());
  ASSERT_TRUE(rig.driver->connect().is_ok());
  ASSERT_TRUE(rig.frames(10, 5000 * kSlack));  // warm-up: GLib's per-thread caches fill
  constexpr std::size_t kFrames = 40;
  const std::size_t start = rig.kept.size();
  std::uint64_t ours = 0;
#if defined(RIVERMAP_COUNT_LIBRARY_MALLOC)
  const test::LibraryMallocs lib0 = test::library_mallocs();
#endif
  {
    const auto t0 = Clock_::now();
    test::AllocationScope scope;
    for (int i = 0; i < 100000 && rig.kept.size() < start + kFrames && elapsed_ms(t0) < 10000 * kSlack; ++i) {
      rig.driver->poll_once(20);
    }
    ours = scope.allocations();
  }
  const std::size_t frames = rig.kept.size() - start;
  ASSERT_EQ(frames, kFrames);
  EXPECT_EQ(ours, 0u) << "rivermap code allocated in the read loop";
#if defined(RIVERMAP_COUNT_LIBRARY_MALLOC)
  const test::LibraryMallocs lib1 = test::library_mallocs();
  const double on_thread = static_cast<double>(lib1.thread - lib0.thread - ours) / static_cast<double>(frames);
  const double process = static_cast<double>(lib1.process - lib0.process - ours) / static_cast<double>(frames);
  std::printf("[ info ] Aravis/GLib malloc calls per frame: %.2f on the polling thread, %.2f process-wide "
              "(Aravis' GigE stream thread included)\n", on_thread, process);
  RecordProperty("aravis_mallocs_per_frame_polling_thread", std::to_string(on_thread));
  RecordProperty("aravis_mallocs_per_frame_process", std::to_string(process));
  EXPECT_LE(on_thread, kAravisPollingThreadMallocsPerFrame);
  EXPECT_LE(process, kAravisProcessMallocsPerFrame);
#else
  std::printf("[ info ] library malloc counting is off in sanitizer builds\n");
#endif
}

// ---- the in-process Fake interface -------------------------------------------------

class FakeInterface : public ::testing::Test {
 protected:
  void SetUp() override { set_aravis_interfaces({.gige = false, .usb3 = false, .fake = true}); }
  void TearDown() override { set_aravis_interfaces({}); }
};

TEST_F(FakeInterface, InProcessCameraStreamsTheRampAtTheFrameRate) {
  auto c = parse_uri("aravis://Fake_1?pixel_format=mono8&fps=20&exposure_us=10000&gain_db=0");
  ASSERT_TRUE(c);
  Rig rig(*c, fake_scale(0, 10000));
  ASSERT_TRUE(rig.driver->connect().is_ok());
  EXPECT_STREQ(rig.driver->settings().model.data(), "Fake");
  ASSERT_TRUE(rig.frames(1, 3000 * kSlack));
  const std::size_t first = rig.kept.size();
  constexpr double kWindow_ms = 1500.0, kExpected = 30.0, kTolerance = 3.0;  // 20 Hz
  rig.poll_for(kWindow_ms);
  const std::size_t n = rig.kept.size() - first;
  // Aravis' fake makes its frames on its own thread from the wall clock: on
  // a loaded machine it makes fewer, never more. Under a sanitizer beside
  // other tests (a TSan CI run saw 22; 14-17 here with 3 busy loops on the 2
  // cores) only a loose lower bound holds: the rate is checked in release.
  EXPECT_LE(static_cast<double>(n), kExpected + kTolerance);
  EXPECT_GE(static_cast<double>(n), kSlack > 1.0 ? kExpected / (2.0 * kSlack) : kExpected - kTolerance);
  for (const Kept& k : rig.kept) {
    EXPECT_EQ(k.ramp_errors, 0u) << "frame " << k.meta.device_frame_id;
    EXPECT_EQ(k.width, kFakeSide);
    EXPECT_EQ(k.encoding, msg::PIXEL_ENCODING_MONO8);
  }
  std::printf("[ info ] in-process fake: %zu frames in 1500 ms, ramp exact\n", n);
}

struct StereoRun {
  std::size_t window_pairs = 0;  // pairs made in the measured window
  std::vector<std::uint32_t> seq;
  std::size_t bad_planes = 0;
  std::vector<TimeNs> sample;
};

void run_stereo(TriggerMode trigger, double fps, double window_ms, StereoRun& run, StereoHealth& warm,
                StereoHealth& health, std::uint64_t& allocations) {
  AravisCameraApi left_api, right_api;
  SteadyClock clock;
  StereoConfig sc;
  auto base = parse_uri("aravis://Fake_1?pixel_format=mono8&exposure_us=10000&buffers=8");
  ASSERT_TRUE(base);
  sc.left = sc.right = *base;
  sc.left.fps = sc.right.fps = fps;
  sc.left.trigger = sc.right.trigger = trigger;
  run.seq.reserve(4000);
  run.sample.reserve(4000);
  StereoPair pair(sc, left_api, right_api, clock, [&](const msg::StereoImage& p) {
    if (run.seq.size() < run.seq.capacity()) {
      run.seq.push_back(p.frame_seq());
      run.sample.push_back(p.timestamp_sample());
    }
    for (const msg::ImagePlane* plane : {&p.left(), &p.right()}) {
      if (plane->width_px() != kFakeSide || plane->height_px() != kFakeSide ||
          plane->data().size() != static_cast<std::size_t>(kFakeSide) * kFakeSide) {
        ++run.bad_planes;
      }
    }
  });
  ASSERT_TRUE(pair.connect().is_ok());
  const auto t_warm = Clock_::now();
  for (int i = 0; i < 100000 && run.seq.size() < 3 && elapsed_ms(t_warm) < 3000 * kSlack; ++i) pair.poll_once(20);
  ASSERT_GE(run.seq.size(), 3u);
  warm = pair.health();
  const std::size_t warm_pairs = run.seq.size();
  run.window_pairs = 0;
  const auto t0 = Clock_::now();
  test::AllocationScope scope;
  for (int i = 0; i < 100000 && elapsed_ms(t0) < window_ms; ++i) pair.poll_once(20);
  allocations = scope.allocations();
  health = pair.health();
  run.window_pairs = run.seq.size() - warm_pairs;
  pair.stop();
}

// After the warm-up (the left camera starts streaming a connect earlier, so
// its first frames have no partner), an image goes unmatched only when its
// partner never came: the partner's stream had no free buffer (an underrun:
// the polling thread was late, e.g. on a loaded machine) or dropped it. One
// more is allowed for a frame pending at the edge of the window.
void expect_unmatched_explained(const StereoHealth& a, const StereoHealth& b) {
  auto lost = [](const CameraHealth& x, const CameraHealth& y) {
    return (y.stream_underruns - x.stream_underruns) + (y.incomplete - x.incomplete) +
           (y.format_mismatches - x.format_mismatches);
  };
  const std::uint64_t ul = b.unmatched_left - a.unmatched_left, ur = b.unmatched_right - a.unmatched_right;
  EXPECT_LE(ul, 1u + lost(a.right, b.right));
  EXPECT_LE(ur, 1u + lost(a.left, b.left));
  std::printf("[ info ] unmatched in the window: left %llu right %llu (at warm-up %llu/%llu); underruns %llu/%llu\n",
              static_cast<unsigned long long>(ul), static_cast<unsigned long long>(ur),
              static_cast<unsigned long long>(a.unmatched_left), static_cast<unsigned long long>(a.unmatched_right),
              static_cast<unsigned long long>(b.left.stream_underruns),
              static_cast<unsigned long long>(b.right.stream_underruns));
}

TEST_F(FakeInterface, StereoPairOfTwoFakeCamerasIsMatched) {
  StereoRun run;
  StereoHealth warm, h;
  std::uint64_t allocations = 0;
  run_stereo(TriggerMode::kFree, 10, 2000, run, warm, h, allocations);
  if (HasFatalFailure()) return;
  // Both free-running fakes start each frame on the realtime clock's 100 ms boundaries.
  EXPECT_NEAR(static_cast<double>(run.window_pairs), 20, std::max(2.0, 2.0 * kSlack));
  EXPECT_EQ(run.bad_planes, 0u);
  for (std::size_t i = 1; i < run.seq.size(); ++i) {
    EXPECT_EQ(run.seq[i], run.seq[i - 1] + 1);
    const double dt_ms = static_cast<double>(run.sample[i] - run.sample[i - 1]) / 1e6;
    EXPECT_NEAR(dt_ms, 100.0, 10.0 * kSlack) << "pair " << i;
  }
  expect_unmatched_explained(warm, h);
  EXPECT_EQ(allocations, 0u) << "rivermap code allocated while matching pairs";
  std::printf("[ info ] free 10 Hz: %zu pairs in 2000 ms; left frames %llu, right frames %llu\n", run.window_pairs,
              static_cast<unsigned long long>(h.left.frames), static_cast<unsigned long long>(h.right.frames));
}

TEST_F(FakeInterface, StereoPairOnTheFakesSharedTrigger) {
  // Line0 on both: the in-process fake fires at 25 Hz on shared 40 ms
  // boundaries, standing in for the rig's one trigger pulse.
  StereoRun run;
  StereoHealth warm, h;
  std::uint64_t allocations = 0;
  run_stereo(TriggerMode::kLine0, 25, 2000, run, warm, h, allocations);
  if (HasFatalFailure()) return;
  EXPECT_NEAR(static_cast<double>(run.window_pairs), 50, std::max(3.0, 3.0 * kSlack));
  EXPECT_EQ(run.bad_planes, 0u);
  expect_unmatched_explained(warm, h);
  EXPECT_EQ(allocations, 0u);
  std::printf("[ info ] shared 25 Hz trigger: %zu pairs in 2000 ms\n", run.window_pairs);
}

// ---- no camera -----------------------------------------------------------------------

class NoCamera : public ::testing::Test {
 protected:
  void TearDown() override { set_aravis_interfaces({}); }
};

TEST_F(NoCamera, UnknownDeviceIdIsAClearError) {
  // A device id would make the GigE interface broadcast a discovery on every
  // interface: it is disabled, so only USB3 Vision is asked (nothing is sent).
  set_aravis_interfaces({.gige = false, .usb3 = true, .fake = false});
  CameraConfig c = gv_config();
  c.device = "NoSuchCamera-0";
  Rig rig(c);
  const auto t0 = Clock_::now();
  const Status st = rig.driver->connect();
  ASSERT_FALSE(st);
  EXPECT_EQ(st.code(), ErrorCode::kNotFound);
  EXPECT_NE(st.message().find("NoSuchCamera-0"), std::string::npos) << st.message();
  EXPECT_NE(st.message().find("not found"), std::string::npos) << st.message();
  EXPECT_LT(elapsed_ms(t0), 5000.0);
  std::printf("[ info ] %s (%.0f ms)\n", st.to_string().c_str(), elapsed_ms(t0));
  // Through the poll loop: counted, kept in the health, retried later.
  rig.driver->poll_once(0);
  const CameraHealth h = rig.driver->health();
  EXPECT_EQ(h.connect_failures, 1u);
  EXPECT_NE(std::string(h.last_error_text()).find("NoSuchCamera-0"), std::string::npos) << h.last_error_text();
  EXPECT_FALSE(h.streaming);
}

TEST_F(NoCamera, NothingAtALoopbackAddressIsAClearError) {
  set_aravis_interfaces({.gige = true, .usb3 = false, .fake = false});
  CameraConfig c = gv_config();
  c.device = "127.0.0.2";  // loopback, unicast, and nobody listening
  Rig rig(c);
  const auto t0 = Clock_::now();
  const Status st = rig.driver->connect();
  ASSERT_FALSE(st);
  EXPECT_EQ(st.code(), ErrorCode::kNotFound);
  EXPECT_NE(st.message().find("127.0.0.2"), std::string::npos) << st.message();
  EXPECT_LT(elapsed_ms(t0), 10000.0 * kSlack);
  std::printf("[ info ] %s (%.0f ms: Aravis' 5 x 500 ms GVCP retries)\n", st.to_string().c_str(), elapsed_ms(t0));
}

// ---- real hardware -------------------------------------------------------------------

TEST(Hardware, Line0TriggeredStereoRig) {
  const char* l = std::getenv("RIVERMAP_ARAVIS_LEFT");
  const char* r = std::getenv("RIVERMAP_ARAVIS_RIGHT");
  if (l == nullptr || r == nullptr) {
    GTEST_SKIP() << "needs two real cameras wired to one Line0 trigger pulse: set RIVERMAP_ARAVIS_LEFT and "
                    "RIVERMAP_ARAVIS_RIGHT to their IPv4 addresses (and RIVERMAP_ARAVIS_FORMAT, default bayer_rggb8)";
  }
  const char* fmt = std::getenv("RIVERMAP_ARAVIS_FORMAT");
  auto left = parse_uri(std::string("aravis://") + l + "?trigger=line0&pixel_format=" + (fmt ? fmt : "bayer_rggb8"));
  ASSERT_TRUE(left) << left.status().to_string();
  StereoConfig sc;
  sc.left = sc.right = *left;
  sc.right.device = r;
  AravisCameraApi la, ra;
  SteadyClock clock;
  std::size_t pairs = 0;
  StereoPair pair(sc, la, ra, clock, [&](const msg::StereoImage&) { ++pairs; });
  ASSERT_TRUE(pair.connect().is_ok());
  const auto t0 = Clock_::now();
  for (int i = 0; i < 100000 && pairs < 10 && elapsed_ms(t0) < 20000; ++i) pair.poll_once(50);
  EXPECT_GE(pairs, 10u) << "no trigger pulses?";
  const StereoHealth h = pair.health();
  EXPECT_EQ(h.left.incomplete + h.right.incomplete, 0u);
}

}  // namespace
}  // namespace rivermap::drivers::aravis_camera

// ThreadSanitizer suppressions of this binary (added to any TSAN_OPTIONS
// suppressions file, e.g. tools/tsan.supp in the tsan preset). Debian's
// Aravis 0.8.26 and GLib 2.74 are not built with TSan, and GLib's GMutex,
// GCond and GAsyncQueue synchronise through raw futex syscalls, which TSan
// does not see. So what Aravis does under its own locks through intercepted
// calls - poll/recv on the GVCP socket it shares between the caller and its
// heartbeat thread, eventfd/write/close on GLib's wakeup fds - looks
// unordered. Without these lines the suite reports 10 such races, every one
// with Aravis/GIO/GLib frames on both sides, none in rivermap code; races in
// rivermap code still fail. The pixel buffers are ordered by atomics in
// rivermap code (aravis_api.hpp), so they need no suppression.
#if defined(__SANITIZE_THREAD__)
#define RIVERMAP_TSAN 1
#elif defined(__has_feature)
#if __has_feature(thread_sanitizer)
#define RIVERMAP_TSAN 1
#endif
#endif
#if defined(RIVERMAP_TSAN)
extern "C" const char* __tsan_default_suppressions() {
  return "race:libaravis-0.8.so.0\n"
         "race:libgio-2.0.so.0\n"
         "race:libglib-2.0.so.0\n";
}
#endif

namespace rivermap::drivers::aravis_camera {
namespace {

class AravisEnvironment : public ::testing::Environment {
 public:
  void TearDown() override { aravis_shutdown(); }
};
[[maybe_unused]] const auto* const kEnvironment = ::testing::AddGlobalTestEnvironment(new AravisEnvironment);

}  // namespace
}  // namespace rivermap::drivers::aravis_camera

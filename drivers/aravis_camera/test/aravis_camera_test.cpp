// The Aravis driver's logic against the scripted camera (no Aravis, no
// real time: a SimClock moves only when the test says): URI and config
// parsing, the pixel format table, the timestamp model (known answers), frame
// publication, fault counting, the stall/reconnect state machine, stereo
// matching, and the allocation-free read loop.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "drivers/aravis_camera/aravis_camera.hpp"
#include "drivers/aravis_camera/scripted_camera.hpp"
#include "drivers/aravis_camera/stereo_pair.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::drivers::aravis_camera {
namespace {

constexpr TimeNs kMs = kNsPerMs;
constexpr TimeNs kT0 = 1000 * kNsPerSecond;  // mission clock at the start of each test

bool contains(const std::string& s, std::string_view part) { return s.find(part) != std::string::npos; }

// ---- URI ----------------------------------------------------------------------------

TEST(AravisUri, AddressAloneTakesTheDefaults) {
  auto c = parse_uri("aravis://127.0.0.1");
  ASSERT_TRUE(c) << c.status().to_string();
  EXPECT_EQ(c->device, "127.0.0.1");
  const CameraConfig d;
  EXPECT_EQ(c->encoding, d.encoding);
  EXPECT_EQ(c->fps, d.fps);
  EXPECT_EQ(c->exposure_us, d.exposure_us);
  EXPECT_EQ(c->trigger, d.trigger);
}

TEST(AravisUri, DeviceIdWithEveryQueryKey) {
  auto c = parse_uri(
      "aravis://Basler-21234567?fps=12.5&exposure_us=800&gain_db=3.5&pixel_format=mono8&trigger=line0&buffers=8"
      "&stall_timeout_ms=250&backoff_max_ms=1000&frame_id=camera_right");
  ASSERT_TRUE(c) << c.status().to_string();
  EXPECT_EQ(c->device, "Basler-21234567");
  EXPECT_DOUBLE_EQ(c->fps, 12.5);
  EXPECT_DOUBLE_EQ(c->exposure_us, 800);
  EXPECT_DOUBLE_EQ(c->gain_db, 3.5);
  EXPECT_EQ(c->encoding, msg::PIXEL_ENCODING_MONO8);
  EXPECT_EQ(c->trigger, TriggerMode::kLine0);
  EXPECT_EQ(c->buffers, 8);
  EXPECT_EQ(c->stall_timeout_ms, 250);
  EXPECT_EQ(c->backoff_max_ms, 1000);
  EXPECT_EQ(c->camera_frame, msg::FRAME_CAMERA_RIGHT);
}

TEST(AravisUri, PercentEscapesAndBaseConfig) {
  CameraConfig base;
  base.fps = 9;
  auto c = parse_uri("aravis://Aravis%2DFake-GV01?trigger=software", base);
  ASSERT_TRUE(c) << c.status().to_string();
  EXPECT_EQ(c->device, "Aravis-Fake-GV01");
  EXPECT_EQ(c->trigger, TriggerMode::kSoftware);
  EXPECT_DOUBLE_EQ(c->fps, 9);  // untouched keys keep the base
}

TEST(AravisUri, BadInputIsRefusedNamingTheKey) {
  struct Case {
    const char* uri;
    std::vector<std::string_view> says;
  };
  const std::vector<Case> cases = {
      {"aravis://x?fsp=5", {"unknown key 'fsp'", "fps", "exposure_us"}},
      {"aravis://x?fps=abc", {"key 'fps'", "'abc' is not a number"}},
      {"aravis://x?fps=1000", {"key 'fps' = 1000", "outside the allowed range [0.1, 200] Hz"}},
      {"aravis://x?buffers=2.5", {"key 'buffers'", "not an integer"}},
      {"aravis://x?trigger=sometimes", {"key 'trigger'", "free|software|line0"}},
      {"aravis://x?pixel_format=yuv422", {"key 'pixel_format'", "mono8|mono16|rgb8|bgr8|bayer_rggb8"}},
      {"aravis://x?fps=5&fps=6", {"key 'fps' given twice"}},
      {"aravis://x?device=y", {"unknown key 'device'"}},
      {"aravis://x?fps", {"key 'fps' has no value"}},
      {"aravis://x?fps=", {"key 'fps'", "is not a number"}},
      {"aravis://", {"no device"}},
      {"aravis://%zz", {"malformed %-escape"}},
      {"http://127.0.0.1", {"expected aravis://"}},
  };
  for (const Case& k : cases) {
    auto c = parse_uri(k.uri);
    ASSERT_FALSE(c) << k.uri;
    EXPECT_EQ(c.status().code(), ErrorCode::kInvalidArgument) << k.uri;
    EXPECT_TRUE(contains(c.status().message(), std::string("aravis URI '") + k.uri + "'")) << c.status().message();
    for (std::string_view s : k.says) EXPECT_TRUE(contains(c.status().message(), s)) << k.uri << " -> " << c.status().message();
  }
}

// ---- config ------------------------------------------------------------------------

TEST(AravisConfig, SpecTablesAreValid) {
  EXPECT_TRUE(config::Config::validate_specs("aravis_camera", kParams).is_ok());
  EXPECT_TRUE(config::Config::validate_specs("aravis_stereo", kStereoParams).is_ok());
}

TEST(AravisConfig, EmptyConfigGivesTheDefaults) {
  auto c = AravisCameraDriver::config_from(config::Config::empty());
  ASSERT_TRUE(c) << c.status().to_string();
  const CameraConfig d;
  EXPECT_EQ(c->device, d.device);
  EXPECT_EQ(c->encoding, d.encoding);
  EXPECT_EQ(c->exposure_us, d.exposure_us);
  EXPECT_EQ(c->gain_db, d.gain_db);
  EXPECT_EQ(c->fps, d.fps);
  EXPECT_EQ(c->buffers, d.buffers);
  EXPECT_EQ(c->trigger, d.trigger);
  EXPECT_EQ(c->stall_timeout_ms, d.stall_timeout_ms);
  EXPECT_EQ(c->backoff_max_ms, d.backoff_max_ms);
  EXPECT_EQ(c->camera_frame, d.camera_frame);
}

TEST(AravisConfig, SectionValuesAndRejections) {
  auto cfg = config::Config::load_string(
      "aravis_camera:\n  device: Aravis-GV01\n  pixel_format: rgb8\n  exposure_us: 1200\n  gain_db: 6\n"
      "  fps: 15\n  buffers: 6\n  trigger: line0\n  stall_timeout_ms: 300\n  frame_id: camera_right\n",
      "cam.yaml");
  ASSERT_TRUE(cfg) << cfg.status().to_string();
  auto c = AravisCameraDriver::config_from(*cfg);
  ASSERT_TRUE(c) << c.status().to_string();
  EXPECT_EQ(c->device, "Aravis-GV01");
  EXPECT_EQ(c->encoding, msg::PIXEL_ENCODING_RGB8);
  EXPECT_DOUBLE_EQ(c->exposure_us, 1200);
  EXPECT_DOUBLE_EQ(c->gain_db, 6);
  EXPECT_DOUBLE_EQ(c->fps, 15);
  EXPECT_EQ(c->buffers, 6);
  EXPECT_EQ(c->trigger, TriggerMode::kLine0);
  EXPECT_EQ(c->stall_timeout_ms, 300);
  EXPECT_EQ(c->camera_frame, msg::FRAME_CAMERA_RIGHT);

  auto bad = config::Config::load_string("aravis_camera:\n  fps: 0\n  trigger: maybe\n", "bad.yaml");
  ASSERT_TRUE(bad);
  auto r = AravisCameraDriver::config_from(*bad);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.status().code(), ErrorCode::kConfig);
  EXPECT_TRUE(contains(r.status().message(), "aravis_camera.fps")) << r.status().message();
  EXPECT_TRUE(contains(r.status().message(), "aravis_camera.trigger")) << r.status().message();

  auto stereo = config::Config::load_string("aravis_stereo:\n  left_device: 10.0.0.11\n", "s.yaml");
  ASSERT_TRUE(stereo);
  auto sr = StereoPair::config_from(*stereo);
  ASSERT_FALSE(sr);
  EXPECT_TRUE(contains(sr.status().message(), "right_device")) << sr.status().message();
}

// ---- pixel formats -----------------------------------------------------------------

TEST(AravisPixelFormats, TableMapsProjectEncodingsToGenicam) {
  ASSERT_NE(find_encoding("bayer_rggb8"), nullptr);
  EXPECT_EQ(find_encoding("bayer_rggb8")->names[0], "BayerRG8");
  EXPECT_EQ(find_encoding("bayer_rggb8")->encoding, msg::PIXEL_ENCODING_BAYER_RGGB8);
  EXPECT_EQ(find_encoding("mono16")->bytes_per_pixel, 2u);
  EXPECT_EQ(find_encoding("rgb8")->bytes_per_pixel, 3u);
  EXPECT_EQ(find_encoding(msg::PIXEL_ENCODING_MONO8)->encoding_name, "mono8");
  EXPECT_EQ(find_pfnc(kPfncBayerRg8)->encoding_name, "bayer_rggb8");
  EXPECT_EQ(find_encoding("yuv422"), nullptr);
  EXPECT_EQ(find_pfnc(0x01080008u), nullptr);  // BayerGR8: no rivermap encoding

  auto rgb = choose_pixel_format("cam", *find_encoding("rgb8"), {"Mono8", "RGB8Packed"});
  ASSERT_TRUE(rgb);
  EXPECT_EQ(*rgb, "RGB8Packed");
}

TEST(AravisPixelFormats, RefusalListsWhatTheCameraOffers) {
  auto r = choose_pixel_format("cam", *find_encoding("bgr8"), {"Mono8", "BayerGR8", "RGB8"});
  ASSERT_FALSE(r);
  EXPECT_EQ(r.status().code(), ErrorCode::kUnsupported);
  const std::string& m = r.status().message();
  EXPECT_TRUE(contains(m, "'bgr8' needs BGR8 or BGR8Packed")) << m;
  EXPECT_TRUE(contains(m, "it offers: Mono8, BayerGR8, RGB8")) << m;
  EXPECT_TRUE(contains(m, "usable as rivermap encodings: mono8 (Mono8), rgb8 (RGB8)")) << m;
}

// ---- timestamps --------------------------------------------------------------------

TEST(AravisTimestamps, FallbackIsArrivalMinusHalfExposure) {
  TimestampMapper m;
  m.set_host_offset(-static_cast<std::int64_t>(500 * kMs));  // mission = host - 0.5 s
  const auto s = m.stamp(0, 2000 * kMs, 0, 4 * kMs);
  EXPECT_FALSE(s.from_device);
  EXPECT_EQ(s.sample_ns, 1500 * kMs - 2 * kMs);
  const auto p = m.stamp(0, 0, 777 * kMs, 4 * kMs);  // no system timestamp: the pop time
  EXPECT_EQ(p.sample_ns, 775 * kMs);
}

TEST(AravisTimestamps, DeviceOffsetIsTheMinimumLatencyAndRemovesJitter) {
  TimestampMapper m;
  const std::uint64_t dev0 = 3'000'000 * kMs;  // camera clock, unrelated to the host's
  const std::int64_t true_offset = static_cast<std::int64_t>(kT0) - static_cast<std::int64_t>(dev0);
  const TimeNs exposure = 10 * kMs;
  // Arrival = end of exposure + latency; latencies in ms, the minimum (1 ms) at frame 3.
  const int latency_ms[] = {4, 3, 6, 1, 5, 2, 7, 3, 4, 2};
  TimeNs last = 0;
  for (int k = 0; k < 10; ++k) {
    const std::uint64_t dev = dev0 + static_cast<std::uint64_t>(k) * 100 * kMs;
    const TimeNs end = static_cast<TimeNs>(static_cast<std::int64_t>(dev) + true_offset) + exposure;
    const auto s = m.stamp(dev, end + static_cast<TimeNs>(latency_ms[k]) * kMs, 0, exposure);
    EXPECT_TRUE(s.from_device);
    // Until frame 3 the estimate is the smallest latency seen so far.
    int min_lat = latency_ms[0];
    for (int j = 0; j <= k; ++j) min_lat = std::min(min_lat, latency_ms[j]);
    const TimeNs want = static_cast<TimeNs>(static_cast<std::int64_t>(dev) + true_offset) + exposure / 2 +
                        static_cast<TimeNs>(min_lat) * kMs;
    EXPECT_EQ(s.sample_ns, want) << "frame " << k;
    if (k > 3) {
      EXPECT_EQ(s.sample_ns - last, 100 * kMs) << "jitter left at frame " << k;
    }
    last = s.sample_ns;
  }
  EXPECT_TRUE(m.device_offset_valid());
  EXPECT_EQ(m.device_offset_ns(), true_offset + static_cast<std::int64_t>(1 * kMs));
  EXPECT_EQ(m.resyncs(), 0u);
}

TEST(AravisTimestamps, LateFramesDoNotMoveTheOffsetButAResetDoes) {
  TimestampMapper m;
  const TimeNs exposure = 2 * kMs;
  auto arrive = [&](std::uint64_t dev, TimeNs extra) { return kT0 + dev + exposure + extra; };
  for (int k = 0; k < 10; ++k) {
    const std::uint64_t dev = static_cast<std::uint64_t>(k + 1) * 50 * kMs;
    m.stamp(dev, arrive(dev, 1 * kMs), 0, exposure);
  }
  const std::int64_t offset = m.device_offset_ns();
  // One frame 300 ms late (a stalled transfer): stamped on the model, offset kept.
  const auto late = m.stamp(550 * kMs, arrive(550 * kMs, 300 * kMs), 0, exposure);
  EXPECT_EQ(late.sample_ns, kT0 + 550 * kMs + 1 * kMs + exposure / 2);
  EXPECT_EQ(m.device_offset_ns(), offset);
  EXPECT_EQ(m.resyncs(), 0u);
  // The camera reset its clock (timestamps start again near 0): resync at once.
  const auto reset = m.stamp(5 * kMs, kT0 + 2000 * kMs, 0, exposure);
  EXPECT_EQ(m.resyncs(), 1u);
  EXPECT_EQ(reset.sample_ns, kT0 + 2000 * kMs - exposure / 2);
  // A device clock that stopped: three frames in a row far too late resync.
  TimestampMapper s;
  for (int k = 0; k < 10; ++k) s.stamp(static_cast<std::uint64_t>(k + 1) * 50 * kMs, arrive((k + 1) * 50 * kMs, 0), 0, exposure);
  for (int k = 0; k < 3; ++k) s.stamp(500 * kMs, arrive(500 * kMs, static_cast<TimeNs>(k + 1) * 200 * kMs), 0, exposure);
  EXPECT_EQ(s.resyncs(), 1u);
}

TEST(AravisTimestamps, WindowsFollowADeviceClockThatDrifts) {
  // The camera clock runs 100 ppm slow: arrival - device grows 5 us per 50 ms frame.
  TimestampMapper m;
  const TimeNs exposure = 1 * kMs;
  double worst_after_first_window_us = 0;
  for (int k = 0; k < 4 * TimestampMapper::kWindowFrames; ++k) {
    const std::uint64_t dev = static_cast<std::uint64_t>(k) * 50 * kMs;
    const TimeNs mission_end = kT0 + static_cast<TimeNs>(static_cast<double>(dev) * (1.0 + 100e-6)) + exposure;
    const auto s = m.stamp(dev + 1, mission_end + 500'000, 0, exposure);  // 0.5 ms latency, constant
    const double err_us = (static_cast<double>(s.sample_ns) - static_cast<double>(mission_end - exposure / 2 + 500'000)) / 1e3;
    if (k > TimestampMapper::kWindowFrames + TimestampMapper::kStartFrames) {
      worst_after_first_window_us = std::max(worst_after_first_window_us, std::fabs(err_us));
    }
  }
  // 5 us of drift per frame; the estimate is at most two windows stale.
  EXPECT_LT(worst_after_first_window_us, 2.0 * TimestampMapper::kWindowFrames * 5.0);
  EXPECT_GT(worst_after_first_window_us, 0.5 * TimestampMapper::kWindowFrames * 5.0);  // it did drift
  EXPECT_EQ(m.resyncs(), 0u);
}

// ---- the driver against the scripted camera ---------------------------------------

struct Got {
  std::vector<std::uint32_t> seq;
  std::vector<TimeNs> sample;
  std::vector<FrameMeta> meta;
  std::size_t pattern_errors = 0;
  msg::Image last;
};

class ScriptedDriver : public ::testing::Test {
 protected:
  void SetUp() override {
    clock.set(kT0);
    cam.set_host_time(kT0);  // host clock = mission clock: arrivals map 1:1
    got.seq.reserve(256);
    got.sample.reserve(256);
    got.meta.reserve(256);
  }
  std::unique_ptr<AravisCameraDriver> make(const CameraConfig& c) {
    return std::make_unique<AravisCameraDriver>(c, cam, clock, [this](const msg::Image& img, const FrameMeta& m) {
      if (got.seq.size() < got.seq.capacity()) {
        got.seq.push_back(img.frame_seq());
        got.sample.push_back(img.timestamp_sample());
        got.meta.push_back(m);
      }
      const auto& p = img.plane();
      for (std::uint32_t y = 0; y < p.height_px(); ++y) {
        for (std::uint32_t x = 0; x < p.width_px(); ++x) {
          if (p.data()[y * p.stride_bytes() + x] != static_cast<std::uint8_t>((x + y + m.device_frame_id) % 251)) {
            ++got.pattern_errors;
          }
        }
      }
      if (keep_last) last_copy(img);
    });
  }
  void last_copy(const msg::Image& img) { got.last = img; }
  void advance(TimeNs dt) {
    clock.set(clock.now_ns() + dt);
    cam.set_host_time(clock.now_ns());
  }
  static CameraConfig mono(TriggerMode t = TriggerMode::kFree) {
    CameraConfig c;
    c.device = "scripted";
    c.encoding = msg::PIXEL_ENCODING_MONO8;
    c.exposure_us = 2000;
    c.gain_db = 1.5;
    c.fps = 12;
    c.buffers = 6;
    c.trigger = t;
    c.stall_timeout_ms = 100;
    c.backoff_max_ms = 400;
    return c;
  }

  SimClock clock;
  ScriptedCamera cam;
  Got got;
  bool keep_last = false;
};

TEST_F(ScriptedDriver, ConfiguresTheCameraAndPublishesFrames) {
  keep_last = true;
  auto d = make(mono());
  ASSERT_TRUE(d->connect().is_ok());
  EXPECT_EQ(cam.pixel_format(), "Mono8");
  EXPECT_DOUBLE_EQ(cam.exposure_us(), 2000);
  EXPECT_DOUBLE_EQ(cam.gain_db(), 1.5);
  EXPECT_DOUBLE_EQ(cam.frame_rate(), 12);
  EXPECT_EQ(cam.trigger(), TriggerMode::kFree);
  EXPECT_EQ(cam.stream_buffers(), 6u);
  EXPECT_TRUE(d->health().streaming);

  // Frame k exposed on the camera clock at dev0 + k*83 ms, arriving 3 ms after its exposure.
  const std::uint64_t dev0 = 77'000 * kMs;
  for (int k = 0; k < 3; ++k) {
    const std::uint64_t dev = dev0 + static_cast<std::uint64_t>(k) * 83 * kMs;
    const TimeNs arrival = kT0 + 10 * kMs + static_cast<TimeNs>(k) * 83 * kMs + 2 * kMs + 3 * kMs;
    cam.queue(cam.make_frame(100 + static_cast<std::uint64_t>(k), dev, arrival));
  }
  advance(200 * kMs);
  for (int i = 0; i < 3; ++i) EXPECT_TRUE(d->poll_once(0));
  ASSERT_EQ(got.seq.size(), 3u);
  EXPECT_EQ(got.pattern_errors, 0u);
  EXPECT_EQ(got.seq, (std::vector<std::uint32_t>{0, 1, 2}));
  // Equal latencies: every stamp is arrival - exposure/2, i.e. mid-exposure
  // plus the 3 ms latency (the model's constant bias).
  for (int k = 0; k < 3; ++k) {
    EXPECT_EQ(got.sample[static_cast<std::size_t>(k)], kT0 + 10 * kMs + static_cast<TimeNs>(k) * 83 * kMs + 1 * kMs + 3 * kMs);
    EXPECT_TRUE(got.meta[static_cast<std::size_t>(k)].stamped_from_device);
    EXPECT_EQ(got.meta[static_cast<std::size_t>(k)].device_frame_id, 100u + static_cast<std::uint64_t>(k));
  }
  const msg::Image& img = got.last;
  EXPECT_EQ(img.camera_frame(), msg::FRAME_CAMERA_LEFT);
  EXPECT_EQ(img.plane().width_px(), 64);
  EXPECT_EQ(img.plane().height_px(), 48);
  EXPECT_EQ(img.plane().encoding(), msg::PIXEL_ENCODING_MONO8);
  EXPECT_EQ(img.plane().stride_bytes(), 64u);
  EXPECT_EQ(img.plane().data().size(), 64u * 48u);
  EXPECT_FLOAT_EQ(img.plane().exposure_us(), 2000.0f);
  EXPECT_FLOAT_EQ(img.plane().gain_db(), 1.5f);
  EXPECT_EQ(img.timestamp(), kT0 + 200 * kMs);
  const CameraHealth h = d->health();
  EXPECT_EQ(h.frames, 3u);
  EXPECT_EQ(h.count(FrameStatus::kOk), 3u);
  EXPECT_EQ(h.fallback_stamps, 0u);
}

TEST_F(ScriptedDriver, RowPaddingBecomesTheStride) {
  keep_last = true;
  cam.set_geometry(64, 48, 8);
  auto d = make(mono());
  ASSERT_TRUE(d->connect().is_ok());
  ScriptedFrame f = cam.make_frame(0, 5 * kMs, kT0);
  f.x_padding = 0;  // pattern rows of 64, re-laid with 8 bytes of padding each
  ScriptedFrame padded = f;
  padded.x_padding = 8;
  padded.bytes.assign(static_cast<std::size_t>(72) * 48, 0xEE);
  for (std::size_t y = 0; y < 48; ++y) std::memcpy(&padded.bytes[y * 72], &f.bytes[y * 64], 64);
  cam.queue(padded);
  EXPECT_TRUE(d->poll_once(0));
  ASSERT_EQ(got.seq.size(), 1u);
  EXPECT_EQ(got.last.plane().stride_bytes(), 72u);
  EXPECT_EQ(got.last.plane().data().size(), 72u * 48u);
  EXPECT_EQ(got.pattern_errors, 0u);
}

TEST_F(ScriptedDriver, HardwareTriggerLeavesTheFrameRateAlone) {
  auto d = make(mono(TriggerMode::kLine0));
  ASSERT_TRUE(d->connect().is_ok());
  EXPECT_EQ(cam.trigger(), TriggerMode::kLine0);
  EXPECT_DOUBLE_EQ(cam.frame_rate(), 0);  // never written: the pulse rate rules
  EXPECT_TRUE(d->settings().trigger_on);
}

TEST_F(ScriptedDriver, RefusesAPixelFormatTheCameraLacks) {
  cam.set_offered_formats({"Mono8", "Mono12"});
  CameraConfig c = mono();
  c.encoding = msg::PIXEL_ENCODING_BAYER_RGGB8;
  auto d = make(c);
  const Status st = d->connect();
  ASSERT_FALSE(st);
  EXPECT_EQ(st.code(), ErrorCode::kUnsupported);
  EXPECT_TRUE(contains(st.message(), "BayerRG8")) << st.message();
  EXPECT_TRUE(contains(st.message(), "it offers: Mono8, Mono12")) << st.message();
  EXPECT_FALSE(cam.is_open());
  EXPECT_FALSE(d->streaming());
}

TEST_F(ScriptedDriver, IncompleteAndForeignBuffersAreCountedNotPublished) {
  auto d = make(mono());
  ASSERT_TRUE(d->connect().is_ok());
  ScriptedFrame lost;
  lost.status = FrameStatus::kMissingPackets;
  lost.frame_id = 7;
  cam.queue(lost);
  ScriptedFrame timeout;
  timeout.status = FrameStatus::kTimeout;
  cam.queue(timeout);
  ScriptedFrame bayer = cam.make_frame(9, 1, kT0);
  bayer.pfnc = kPfncBayerRg8;  // not what was configured
  cam.queue(bayer);
  cam.queue(cam.make_frame(10, 2, kT0));
  cam.set_statistics({.completed = 2, .failed = 2, .underrun = 3});
  for (int i = 0; i < 4; ++i) EXPECT_TRUE(d->poll_once(0));
  const CameraHealth h = d->health();
  EXPECT_EQ(h.frames, 1u);
  EXPECT_EQ(h.incomplete, 2u);
  EXPECT_EQ(h.count(FrameStatus::kMissingPackets), 1u);
  EXPECT_EQ(h.count(FrameStatus::kTimeout), 1u);
  EXPECT_EQ(h.count(FrameStatus::kOk), 2u);
  EXPECT_EQ(h.format_mismatches, 1u);
  EXPECT_EQ(h.stream_failed, 2u);
  EXPECT_EQ(h.stream_underruns, 3u);
  EXPECT_EQ(got.seq, (std::vector<std::uint32_t>{0}));
  EXPECT_TRUE(contains(std::string(h.last_error_text()), "buffer 9 dropped")) << h.last_error_text();
}

TEST_F(ScriptedDriver, StallRaisesTheTimeoutFaultKeepsPollingAndRecovers) {
  auto d = make(mono());
  ASSERT_TRUE(d->connect().is_ok());
  advance(60 * kMs);
  EXPECT_TRUE(d->poll_once(0));
  EXPECT_FALSE(d->health().stalled);
  advance(60 * kMs);  // 120 ms of silence > 100 ms
  EXPECT_TRUE(d->poll_once(0));
  CameraHealth h = d->health();
  EXPECT_TRUE(h.stalled);
  EXPECT_EQ(h.timeouts, 1u);
  EXPECT_TRUE(h.streaming);
  EXPECT_TRUE(contains(std::string(h.last_error_text()), "timeout: no frame for 100 ms")) << h.last_error_text();
  advance(10 * kMs);
  EXPECT_TRUE(d->poll_once(0));
  EXPECT_EQ(d->health().timeouts, 1u);  // one fault per episode
  cam.queue(cam.make_frame(1, 1, clock.now_ns()));
  EXPECT_TRUE(d->poll_once(0));
  h = d->health();
  EXPECT_FALSE(h.stalled);
  EXPECT_EQ(h.recoveries, 1u);
  EXPECT_EQ(h.frames, 1u);

  // Silent for three stall timeouts: the camera is closed and reopened.
  advance(310 * kMs);
  EXPECT_TRUE(d->poll_once(0));
  EXPECT_FALSE(d->streaming());
  EXPECT_FALSE(cam.is_open());
  EXPECT_TRUE(contains(std::string(d->health().last_error_text()), "reconnecting"));
  EXPECT_TRUE(d->poll_once(0));  // backoff (100 ms) not over: no attempt
  EXPECT_EQ(cam.opens(), 1);
  advance(101 * kMs);
  EXPECT_TRUE(d->poll_once(0));
  EXPECT_TRUE(d->streaming());
  EXPECT_EQ(cam.opens(), 2);
  EXPECT_EQ(d->health().connects, 2u);
  cam.queue(cam.make_frame(2, 2, clock.now_ns()));
  EXPECT_TRUE(d->poll_once(0));
  h = d->health();
  EXPECT_EQ(h.frames, 2u);
  EXPECT_FALSE(h.stalled);
  EXPECT_EQ(h.recoveries, 2u);
}

TEST_F(ScriptedDriver, LostDeviceReconnectsWithExponentialBackoff) {
  auto d = make(mono());
  ASSERT_TRUE(d->connect().is_ok());
  cam.lose_device();
  cam.fail_next_opens(3, Status(ErrorCode::kUnavailable, "scripted: camera unreachable"));
  EXPECT_TRUE(d->poll_once(0));
  EXPECT_EQ(d->health().devices_lost, 1u);
  EXPECT_FALSE(d->streaming());
  // Reopened at once, then after 100, 200 and 400 ms (backoff_max_ms).
  const TimeNs waits[] = {0, 100 * kMs, 200 * kMs, 400 * kMs};
  for (int i = 0; i < 4; ++i) {
    if (waits[i] > 0) {
      advance(waits[i] - 1 * kMs);
      EXPECT_TRUE(d->poll_once(0));
      EXPECT_EQ(cam.opens(), 1 + i) << "attempt " << i << " too early";
      advance(1 * kMs);
    }
    EXPECT_TRUE(d->poll_once(0));
    EXPECT_EQ(cam.opens(), 2 + i) << "attempt " << i;
  }
  const CameraHealth h = d->health();
  EXPECT_TRUE(h.streaming);
  EXPECT_EQ(h.connect_failures, 3u);
  EXPECT_EQ(h.connects, 2u);
}

TEST_F(ScriptedDriver, SoftwareTriggerStallsOnlyAfterATrigger) {
  auto d = make(mono(TriggerMode::kSoftware));
  ASSERT_TRUE(d->connect().is_ok());
  advance(1000 * kMs);  // idle, no trigger: not a stall
  EXPECT_TRUE(d->poll_once(0));
  EXPECT_FALSE(d->health().stalled);
  ASSERT_TRUE(d->software_trigger().is_ok());
  EXPECT_EQ(cam.triggers(), 1);
  advance(50 * kMs);
  EXPECT_TRUE(d->poll_once(0));
  EXPECT_FALSE(d->health().stalled);
  advance(60 * kMs);
  EXPECT_TRUE(d->poll_once(0));
  EXPECT_TRUE(d->health().stalled);
  cam.queue(cam.make_frame(3, 3, clock.now_ns()));
  EXPECT_TRUE(d->poll_once(0));
  EXPECT_FALSE(d->health().stalled);
  advance(5000 * kMs);  // answered: idle again
  EXPECT_TRUE(d->poll_once(0));
  EXPECT_FALSE(d->health().stalled);

  auto free_running = make(mono());
  ASSERT_TRUE(free_running->connect().is_ok());
  const Status st = free_running->software_trigger();
  EXPECT_EQ(st.code(), ErrorCode::kInvalidArgument);
}

TEST_F(ScriptedDriver, ReadLoopAllocatesNothing) {
  auto d = make(mono());
  ASSERT_TRUE(d->connect().is_ok());
  constexpr int kFrames = 40;
  for (int k = 0; k < kFrames + 5; ++k) {
    cam.queue(cam.make_frame(static_cast<std::uint64_t>(k), static_cast<std::uint64_t>(k + 1) * 100 * kMs,
                             kT0 + static_cast<TimeNs>(k) * 100 * kMs));
  }
  for (int k = 0; k < 5; ++k) ASSERT_TRUE(d->poll_once(0));  // warm-up
  std::uint64_t allocations = 0;
  {
    test::AllocationScope scope;
    for (int k = 0; k < kFrames; ++k) d->poll_once(0);
    d->poll_once(0);  // and one empty pop
    allocations = scope.allocations();
  }
  EXPECT_EQ(allocations, 0u);
  EXPECT_EQ(d->health().frames, static_cast<std::uint64_t>(kFrames + 5));
}

// ---- stereo -------------------------------------------------------------------------

msg::Image image_at(TimeNs t, std::uint8_t fill, std::size_t bytes = 16) {
  msg::Image img;
  img.timestamp_sample(t);
  img.plane().width_px(4);
  img.plane().height_px(static_cast<std::uint16_t>(bytes / 4));
  img.plane().stride_bytes(4);
  img.plane().encoding(msg::PIXEL_ENCODING_MONO8);
  img.plane().data().assign(bytes, fill);
  return img;
}

TEST(AravisStereoMatcher, PairsTheClosestStampsWithinTolerance) {
  StereoMatcher m(10 * kMs);
  m.reserve(64);
  EXPECT_FALSE(m.push(false, image_at(100 * kMs, 1), kT0));
  EXPECT_TRUE(m.push(true, image_at(103 * kMs, 2), kT0 + 1));
  const msg::StereoImage& p = m.pair();
  EXPECT_EQ(p.left().data()[0], 1);
  EXPECT_EQ(p.right().data()[0], 2);
  EXPECT_EQ(p.timestamp_sample(), 101 * kMs + kMs / 2);
  EXPECT_EQ(p.timestamp(), kT0 + 1);
  EXPECT_EQ(p.frame_seq(), 0u);
  EXPECT_EQ(p.left().width_px(), 4);
  // Right first this time; the closer of two left candidates wins.
  EXPECT_FALSE(m.push(true, image_at(200 * kMs, 3), kT0));
  EXPECT_TRUE(m.push(false, image_at(205 * kMs, 4), kT0));
  EXPECT_EQ(m.pair().left().data()[0], 4);
  EXPECT_EQ(m.pair().right().data()[0], 3);
  EXPECT_EQ(m.pair().frame_seq(), 1u);
  EXPECT_EQ(m.pairs(), 2u);
  EXPECT_EQ(m.unmatched_left() + m.unmatched_right(), 0u);
}

TEST(AravisStereoMatcher, ImagesThatCanNoLongerMatchAreCounted) {
  StereoMatcher m(10 * kMs);
  m.reserve(64);
  EXPECT_FALSE(m.push(false, image_at(100 * kMs, 1), kT0));  // its right frame was lost
  EXPECT_FALSE(m.push(false, image_at(200 * kMs, 2), kT0));
  EXPECT_TRUE(m.push(true, image_at(201 * kMs, 3), kT0));  // drops left@100
  EXPECT_EQ(m.unmatched_left(), 1u);
  EXPECT_EQ(m.pair().left().data()[0], 2);
  EXPECT_FALSE(m.push(true, image_at(300 * kMs, 4), kT0));
  EXPECT_FALSE(m.push(true, image_at(400 * kMs, 5), kT0));
  EXPECT_TRUE(m.push(false, image_at(402 * kMs, 6), kT0));  // drops right@300
  EXPECT_EQ(m.unmatched_right(), 1u);
  EXPECT_EQ(m.pair().right().data()[0], 5);
  // One side only: its slots fill and the oldest go.
  for (int k = 0; k < 6; ++k) m.push(false, image_at((1000 + 100 * static_cast<TimeNs>(k)) * kMs, 7), kT0);
  EXPECT_EQ(m.unmatched_left(), 1u + 2u);
  m.clear();
  EXPECT_EQ(m.unmatched_left(), 1u + 2u + StereoMatcher::kDepth);
  EXPECT_EQ(m.pairs(), 2u);
}

TEST(AravisStereoMatcher, MatchingAllocatesNothing) {
  StereoMatcher m(10 * kMs);
  m.reserve(4096);
  std::vector<msg::Image> left, right;
  for (int k = 0; k < 20; ++k) {
    left.push_back(image_at(static_cast<TimeNs>(k) * 100 * kMs, 1, 4096));
    right.push_back(image_at(static_cast<TimeNs>(k) * 100 * kMs + kMs, 2, 4096));
  }
  m.push(false, left[0], 0);
  m.push(true, right[0], 0);
  test::AllocationScope scope;
  for (std::size_t k = 1; k < left.size(); ++k) {
    m.push(false, left[k], 0);
    m.push(true, right[k], 0);
  }
  EXPECT_EQ(scope.allocations(), 0u);
  EXPECT_EQ(m.pairs(), 20u);
}

TEST(AravisStereoPair, TwoScriptedCamerasMakePairs) {
  SimClock clock;
  clock.set(kT0);
  ScriptedCamera l("left"), r("right");
  l.set_host_time(kT0);
  r.set_host_time(kT0);
  StereoConfig sc;
  sc.left.device = "L";
  sc.right.device = "R";
  sc.left.encoding = sc.right.encoding = msg::PIXEL_ENCODING_MONO8;
  sc.left.fps = sc.right.fps = 10;  // tolerance 50 ms
  std::vector<msg::StereoImage> pairs;
  StereoPair pair(sc, l, r, clock, [&](const msg::StereoImage& p) { pairs.push_back(p); });
  ASSERT_TRUE(pair.connect().is_ok());
  for (int k = 0; k < 5; ++k) {
    const std::uint64_t dev = static_cast<std::uint64_t>(k + 1) * 100 * kMs;
    const TimeNs arrival = kT0 + dev;
    l.queue(l.make_frame(static_cast<std::uint64_t>(k), dev, arrival));
    if (k != 2) r.queue(r.make_frame(static_cast<std::uint64_t>(k), dev + 7, arrival + 2 * kMs));  // right lost #2
  }
  for (int i = 0; i < 8; ++i) EXPECT_TRUE(pair.poll_once(0));
  const StereoHealth h = pair.health();
  EXPECT_EQ(h.pairs, 4u);
  ASSERT_EQ(pairs.size(), 4u);
  EXPECT_EQ(h.left.frames, 5u);
  EXPECT_EQ(h.right.frames, 4u);
  EXPECT_EQ(h.unmatched_left, 1u);
  for (std::size_t i = 0; i < pairs.size(); ++i) {
    EXPECT_EQ(pairs[i].frame_seq(), i);
    EXPECT_EQ(pairs[i].left().width_px(), 64);
    EXPECT_EQ(pairs[i].right().data().size(), 64u * 48u);
  }
}

}  // namespace
}  // namespace rivermap::drivers::aravis_camera

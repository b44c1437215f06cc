// The V4L2 camera driver against the in-memory FakeV4l2Device (and the real
// seam where no hardware is needed): format negotiation, pixels, timestamps,
// drops, error frames, refused devices, stall and recovery, unplug, the
// allocation-free read loop; the URI parser and the config section.
#include <gtest/gtest.h>

#include <sys/stat.h>

#include <chrono>
#include <cmath>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "drivers/v4l2_camera/fake_v4l2_device.hpp"
#include "drivers/v4l2_camera/v4l2_camera.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::drivers::v4l2_camera {
namespace {

constexpr std::int64_t kMs = 1'000'000;
constexpr std::int64_t kSec = 1'000'000'000;

bool contains(std::string_view text, std::string_view part) { return text.find(part) != std::string_view::npos; }

// What a test keeps of the published images.
struct Kept {
  std::uint32_t frame_seq = 0;
  TimeNs t_sample = 0;
  TimeNs t_publish = 0;
  std::vector<std::uint8_t> data;
};

class Sink {
 public:
  V4l2Camera::FrameCallback callback(bool keep_pixels = true) {
    return [this, keep_pixels](const msg::Image& m) {
      std::lock_guard lock(mu);
      ++count;
      last_frame = m.camera_frame();
      last_plane = m.plane();  // copies: not used by the allocation test (keep_pixels = false)
      if (keep_pixels) kept.push_back({m.frame_seq(), m.timestamp_sample(), m.timestamp(), m.plane().data()});
    };
  }
  std::size_t size() {
    std::lock_guard lock(mu);
    return count;
  }
  std::mutex mu;
  std::size_t count = 0;
  msg::Frame last_frame = msg::FRAME_UNKNOWN;
  msg::ImagePlane last_plane;
  std::vector<Kept> kept;
};

FakeDeviceConfig fake_with(std::vector<FakeFormat> formats) {
  FakeDeviceConfig f;
  f.formats = std::move(formats);
  return f;
}

const FakeFormat kGreyFmt{V4L2_PIX_FMT_GREY, "8-bit Greyscale", 1};
const FakeFormat kYuyvFmt{V4L2_PIX_FMT_YUYV, "YUYV 4:2:2", 2};
const FakeFormat kRggbFmt{V4L2_PIX_FMT_SRGGB8, "8-bit Bayer RGRG/GBGB", 1};
const FakeFormat kBggrFmt{V4L2_PIX_FMT_SBGGR8, "8-bit Bayer BGBG/GRGR", 1};
const FakeFormat kRgbFmt{V4L2_PIX_FMT_RGB24, "24-bit RGB 8-8-8", 3};
const FakeFormat kY16Fmt{V4L2_PIX_FMT_Y16, "16-bit Greyscale", 2};
const FakeFormat kMjpgFmt{V4L2_PIX_FMT_MJPEG, "Motion-JPEG", 1};
const FakeFormat kH264Fmt{V4L2_PIX_FMT_H264, "H.264", 1};

// ---- negotiation ---------------------------------------------------------------------

TEST(V4l2Camera, NegotiationPicksPreferredFormatAndReportsAdjustedSize) {
  FakeDeviceConfig fcfg = fake_with({kYuyvFmt, kGreyFmt, kRggbFmt});
  fcfg.sizes = {{640, 480}, {1280, 960}};
  FakeV4l2Device fake(fcfg);
  SimClock clock;
  CameraConfig cfg;  // default preference: SRGGB8 first
  cfg.width_px = 1280;
  cfg.height_px = 720;
  cfg.fps = 15;
  V4l2Camera cam(cfg, fake, clock, nullptr);
  ASSERT_TRUE(cam.open().is_ok());
  const NegotiatedFormat& f = cam.format();
  EXPECT_EQ(f.format, PixelFormat::kSrggb8);
  EXPECT_EQ(f.fourcc, V4L2_PIX_FMT_SRGGB8);
  EXPECT_EQ(f.width_px, 1280u);
  EXPECT_EQ(f.height_px, 960u);  // the nearest sensor mode
  EXPECT_TRUE(f.size_adjusted);
  EXPECT_EQ(f.bytes_per_line, 1280u);
  EXPECT_EQ(f.encoding, msg::PIXEL_ENCODING_BAYER_RGGB8);
  EXPECT_EQ(f.image_width_px, 1280u);
  EXPECT_EQ(f.image_height_px, 960u);
  EXPECT_EQ(f.image_stride_bytes, 1280u);
  EXPECT_TRUE(f.fps_settable);
  EXPECT_DOUBLE_EQ(f.fps, 15.0);
  EXPECT_STREQ(f.card.data(), "Fake V4L2 camera");
  EXPECT_STREQ(f.driver.data(), "fakecam");
  EXPECT_EQ(fake.pixel_format(), V4L2_PIX_FMT_SRGGB8);
  EXPECT_DOUBLE_EQ(fake.fps(), 15.0);
  EXPECT_TRUE(contains(describe(f), "SRGGB8 1280x960 (asked 1280x720), 15 Hz, 0 buffers -> bayer_rggb8 1280x960 stride 1280"));
}

TEST(V4l2Camera, NegotiationFollowsTheConfiguredOrderAndReportsTheRateSet) {
  FakeDeviceConfig fcfg = fake_with({kYuyvFmt, kGreyFmt});
  fcfg.max_fps = 30;
  FakeV4l2Device fake(fcfg);
  SimClock clock;
  CameraConfig cfg;
  cfg.preference = {PixelFormat::kRgb24, PixelFormat::kYuyv, PixelFormat::kGrey};
  cfg.width_px = 640;
  cfg.height_px = 480;
  cfg.fps = 60;  // above what the sensor does
  V4l2Camera cam(cfg, fake, clock, nullptr);
  ASSERT_TRUE(cam.open().is_ok());
  EXPECT_EQ(cam.format().format, PixelFormat::kYuyv);
  EXPECT_EQ(cam.format().encoding, msg::PIXEL_ENCODING_MONO8);
  EXPECT_EQ(cam.format().bytes_per_line, 1280u);
  EXPECT_EQ(cam.format().image_stride_bytes, 640u);
  EXPECT_FALSE(cam.format().size_adjusted);
  EXPECT_DOUBLE_EQ(cam.format().fps, 30.0);
}

TEST(V4l2Camera, DeviceWithoutRateControlReportsUnknownRate) {
  FakeDeviceConfig fcfg = fake_with({kGreyFmt});
  fcfg.timeperframe = false;
  FakeV4l2Device fake(fcfg);
  SimClock clock;
  V4l2Camera cam({}, fake, clock, nullptr);
  ASSERT_TRUE(cam.open().is_ok());
  EXPECT_FALSE(cam.format().fps_settable);
  EXPECT_DOUBLE_EQ(cam.format().fps, 30.0);  // what G_PARM says it runs at
}

TEST(V4l2Camera, UnsupportedFormatsGiveAnErrorListingWhatTheDeviceOffers) {
  FakeV4l2Device fake(fake_with({kMjpgFmt, kH264Fmt}));
  SimClock clock;
  V4l2Camera cam({}, fake, clock, nullptr);
  const Status st = cam.open();
  ASSERT_FALSE(st.is_ok());
  EXPECT_EQ(st.code(), ErrorCode::kUnsupported);
  EXPECT_TRUE(contains(st.message(), "/dev/video0 (Fake V4L2 camera): none of the preferred pixel formats "
                                     "(SRGGB8, SBGGR8, GREY, YUYV, RGB24, BGR24, Y16) is offered"))
      << st.message();
  EXPECT_TRUE(contains(st.message(), "the device offers MJPG 'Motion-JPEG', H264 'H.264'")) << st.message();
  EXPECT_FALSE(fake.is_open());
}

TEST(V4l2Camera, NonCaptureDevicesAreRefused) {
  SimClock clock;
  {
    FakeDeviceConfig fcfg;
    fcfg.device_caps = V4L2_CAP_VIDEO_OUTPUT | V4L2_CAP_STREAMING;
    FakeV4l2Device fake(fcfg);
    V4l2Camera cam({}, fake, clock, nullptr);
    const Status st = cam.open();
    EXPECT_EQ(st.code(), ErrorCode::kUnsupported);
    EXPECT_TRUE(contains(st.message(), "/dev/video0 (Fake V4L2 camera, driver fakecam) is not a video capture device"))
        << st.message();
    EXPECT_FALSE(fake.is_open());
  }
  {
    FakeDeviceConfig fcfg;
    fcfg.device_caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_READWRITE;
    FakeV4l2Device fake(fcfg);
    V4l2Camera cam({}, fake, clock, nullptr);
    const Status st = cam.open();
    EXPECT_EQ(st.code(), ErrorCode::kUnsupported);
    EXPECT_TRUE(contains(st.message(), "does not support streaming I/O")) << st.message();
  }
  {
    FakeDeviceConfig fcfg;
    fcfg.device_caps = V4L2_CAP_VIDEO_CAPTURE_MPLANE | V4L2_CAP_STREAMING;
    FakeV4l2Device fake(fcfg);
    V4l2Camera cam({}, fake, clock, nullptr);
    const Status st = cam.open();
    EXPECT_EQ(st.code(), ErrorCode::kUnsupported);
    EXPECT_TRUE(contains(st.message(), "multi-planar")) << st.message();
  }
}

TEST(V4l2Camera, MissingAndForbiddenNodesNameThePath) {
  SimClock clock;
  {
    FakeV4l2Device fake;  // only /dev/video0 exists
    CameraConfig cfg;
    cfg.device = "/dev/video7";
    V4l2Camera cam(cfg, fake, clock, nullptr);
    const Status st = cam.start();
    EXPECT_EQ(st.code(), ErrorCode::kNotFound);
    EXPECT_TRUE(contains(st.message(), "no such device /dev/video7")) << st.message();
  }
  {
    FakeDeviceConfig fcfg;
    fcfg.open_errno = EACCES;
    FakeV4l2Device fake(fcfg);
    V4l2Camera cam({}, fake, clock, nullptr);
    const Status st = cam.start();
    EXPECT_EQ(st.code(), ErrorCode::kUnavailable);
    EXPECT_TRUE(contains(st.message(), "permission denied: /dev/video0")) << st.message();
  }
}

TEST(V4l2Camera, ImageLargerThanTheMessageBoundIsRefused) {
  FakeDeviceConfig fcfg = fake_with({kRgbFmt});
  fcfg.sizes = {{2048, 1536}};
  FakeV4l2Device fake(fcfg);
  SimClock clock;
  V4l2Camera cam({}, fake, clock, nullptr);
  const Status st = cam.open();
  EXPECT_EQ(st.code(), ErrorCode::kCapacity);
  EXPECT_TRUE(contains(st.message(), "more than msg::IMAGE_MAX_BYTES")) << st.message();
}

TEST(V4l2Camera, BufferRingTakesWhatTheDeviceGrantsWithinBounds) {
  SimClock clock;
  {
    FakeDeviceConfig fcfg = fake_with({kGreyFmt});
    fcfg.max_buffers = 3;
    FakeV4l2Device fake(fcfg);
    CameraConfig cfg;
    cfg.buffers = 6;
    V4l2Camera cam(cfg, fake, clock, nullptr);
    ASSERT_TRUE(cam.start().is_ok());
    EXPECT_EQ(cam.format().buffers, 3u);
    EXPECT_EQ(fake.mapped_count(), 3);
    EXPECT_EQ(fake.queued_count(), 3u);
    EXPECT_TRUE(fake.streaming());
    cam.stop();
    EXPECT_EQ(fake.mapped_count(), 0);
    EXPECT_EQ(fake.buffer_count(), 0u);
    EXPECT_FALSE(fake.is_open());
  }
  {
    FakeDeviceConfig fcfg = fake_with({kGreyFmt});
    fcfg.min_buffers = 1;
    fcfg.max_buffers = 1;
    FakeV4l2Device fake(fcfg);
    V4l2Camera cam({}, fake, clock, nullptr);
    const Status st = cam.start();
    EXPECT_EQ(st.code(), ErrorCode::kCapacity);
    EXPECT_TRUE(contains(st.message(), "granted 1 of 4 buffers")) << st.message();
    EXPECT_EQ(fake.mapped_count(), 0);
    EXPECT_FALSE(fake.is_open());
  }
}

// ---- pixels --------------------------------------------------------------------------

// Streams one frame of `fmt` at 64x8 (rows padded by 8 bytes) and returns
// the driver and the image it published.
struct OneFrame {
  explicit OneFrame(const FakeFormat& fmt, PixelFormat want) {
    FakeDeviceConfig fcfg = fake_with({kMjpgFmt, fmt});
    fcfg.sizes = {{64, 8}};
    fcfg.row_padding_bytes = 8;
    fake = std::make_unique<FakeV4l2Device>(fcfg);
    CameraConfig cfg;
    cfg.preference = {want};
    cfg.width_px = 64;
    cfg.height_px = 8;
    cfg.camera_frame = msg::FRAME_CAMERA_RIGHT;
    cam = std::make_unique<V4l2Camera>(cfg, *fake, clock, sink.callback());
    ok = cam->start().is_ok();
    ok = ok && fake->capture() && fake->capture();  // frames 0 and 1
    ok = ok && cam->poll_once(0);
  }
  SimClock clock;
  Sink sink;
  std::unique_ptr<FakeV4l2Device> fake;
  std::unique_ptr<V4l2Camera> cam;
  bool ok = false;
};

TEST(V4l2Camera, GreyPixelsArriveExactlyWithTightStride) {
  OneFrame f(kGreyFmt, PixelFormat::kGrey);
  ASSERT_TRUE(f.ok);
  ASSERT_EQ(f.sink.kept.size(), 2u);
  EXPECT_EQ(f.fake->bytes_per_line(), 72u);
  const msg::ImagePlane& p = f.sink.last_plane;
  EXPECT_EQ(p.width_px(), 64);
  EXPECT_EQ(p.height_px(), 8);
  EXPECT_EQ(p.encoding(), msg::PIXEL_ENCODING_MONO8);
  EXPECT_EQ(p.stride_bytes(), 64u);
  EXPECT_TRUE(std::isnan(p.exposure_us()));
  EXPECT_EQ(f.sink.last_frame, msg::FRAME_CAMERA_RIGHT);
  for (std::uint32_t seq = 0; seq < 2; ++seq) {
    const std::vector<std::uint8_t>& d = f.sink.kept[seq].data;
    ASSERT_EQ(d.size(), 64u * 8u);
    int wrong = 0;
    for (std::uint32_t r = 0; r < 8; ++r) {
      for (std::uint32_t c = 0; c < 64; ++c) wrong += d[r * 64 + c] != FakeV4l2Device::pattern_byte(seq, r, c);
    }
    EXPECT_EQ(wrong, 0) << "frame " << seq;
    EXPECT_EQ(f.sink.kept[seq].frame_seq, seq);
  }
}

TEST(V4l2Camera, YuyvKeepsTheLuma) {
  OneFrame f(kYuyvFmt, PixelFormat::kYuyv);
  ASSERT_TRUE(f.ok);
  const msg::ImagePlane& p = f.sink.last_plane;
  EXPECT_EQ(p.encoding(), msg::PIXEL_ENCODING_MONO8);
  EXPECT_EQ(p.stride_bytes(), 64u);
  const std::vector<std::uint8_t>& d = f.sink.kept[0].data;
  int wrong = 0;
  for (std::uint32_t r = 0; r < 8; ++r) {
    for (std::uint32_t x = 0; x < 64; ++x) wrong += d[r * 64 + x] != FakeV4l2Device::pattern_byte(0, r, 2 * x);
  }
  EXPECT_EQ(wrong, 0);
}

TEST(V4l2Camera, RgbAndY16AreCopiedRowByRow) {
  {
    OneFrame f(kRgbFmt, PixelFormat::kRgb24);
    ASSERT_TRUE(f.ok);
    EXPECT_EQ(f.sink.last_plane.encoding(), msg::PIXEL_ENCODING_RGB8);
    EXPECT_EQ(f.sink.last_plane.stride_bytes(), 192u);
    const std::vector<std::uint8_t>& d = f.sink.kept[1].data;
    ASSERT_EQ(d.size(), 192u * 8u);
    int wrong = 0;
    for (std::uint32_t r = 0; r < 8; ++r) {
      for (std::uint32_t c = 0; c < 192; ++c) wrong += d[r * 192 + c] != FakeV4l2Device::pattern_byte(1, r, c);
    }
    EXPECT_EQ(wrong, 0);
  }
  {
    OneFrame f(kY16Fmt, PixelFormat::kY16);
    ASSERT_TRUE(f.ok);
    EXPECT_EQ(f.sink.last_plane.encoding(), msg::PIXEL_ENCODING_MONO16);
    EXPECT_EQ(f.sink.last_plane.stride_bytes(), 128u);
    EXPECT_EQ(f.sink.kept[0].data[128 * 3 + 5], FakeV4l2Device::pattern_byte(0, 3, 5));
  }
}

TEST(V4l2Camera, BayerRggbIsPassedThroughAndBggrIsCroppedToRggb) {
  {
    OneFrame f(kRggbFmt, PixelFormat::kSrggb8);
    ASSERT_TRUE(f.ok);
    EXPECT_EQ(f.sink.last_plane.encoding(), msg::PIXEL_ENCODING_BAYER_RGGB8);
    EXPECT_EQ(f.sink.last_plane.width_px(), 64);
    EXPECT_EQ(f.sink.kept[0].data[64 * 7 + 63], FakeV4l2Device::pattern_byte(0, 7, 63));
  }
  {
    OneFrame f(kBggrFmt, PixelFormat::kSbggr8);
    ASSERT_TRUE(f.ok);
    const msg::ImagePlane& p = f.sink.last_plane;
    EXPECT_EQ(p.encoding(), msg::PIXEL_ENCODING_BAYER_RGGB8);
    EXPECT_EQ(p.width_px(), 62);
    EXPECT_EQ(p.height_px(), 6);
    EXPECT_EQ(p.stride_bytes(), 62u);
    const std::vector<std::uint8_t>& d = f.sink.kept[0].data;
    ASSERT_EQ(d.size(), 62u * 6u);
    int wrong = 0;
    for (std::uint32_t r = 0; r < 6; ++r) {
      for (std::uint32_t c = 0; c < 62; ++c) wrong += d[r * 62 + c] != FakeV4l2Device::pattern_byte(0, r + 1, c + 1);
    }
    EXPECT_EQ(wrong, 0);
  }
}

// ---- time ----------------------------------------------------------------------------

TEST(V4l2Time, MonotonicToMissionIsExact) {
  EXPECT_EQ(monotonic_to_mission(100 * kSec + 10'250'000, 900 * kSec + 123'456'784, 0),
            static_cast<TimeNs>(1000 * kSec + 133'706'784));
  EXPECT_EQ(monotonic_to_mission(5 * kSec, -2 * kSec, -kSec), static_cast<TimeNs>(2 * kSec));
  EXPECT_EQ(monotonic_to_mission(5 * kSec, -6 * kSec, 0), 0u);  // before the mission clock began
  timeval tv{};
  tv.tv_sec = 100;
  tv.tv_usec = 10'250;
  EXPECT_EQ(timeval_ns(tv), 100 * kSec + 10'250'000);
  EXPECT_EQ(mid_exposure_shift_ns(V4L2_BUF_FLAG_TSTAMP_SRC_SOE, 4 * kMs), 2 * kMs);
  EXPECT_EQ(mid_exposure_shift_ns(V4L2_BUF_FLAG_TSTAMP_SRC_EOF, 4 * kMs), -2 * kMs);
  EXPECT_EQ(mid_exposure_shift_ns(V4L2_BUF_FLAG_TSTAMP_SRC_SOE, 0), 0);
}

TEST(V4l2Time, OffsetIsMeasuredAgainstTheDeviceClock) {
  FakeV4l2Device fake;
  fake.set_monotonic_ns(100 * kSec + 5);
  SimClock clock;
  clock.set(1000 * kSec + 123'456'789);
  EXPECT_EQ(measure_clock_offset(fake, clock), 900 * kSec + 123'456'784);
}

TEST(V4l2Camera, TimestampsAreConvertedToMidExposureOnTheMissionClock) {
  FakeV4l2Device fake(fake_with({kGreyFmt}));
  fake.set_monotonic_ns(100 * kSec + 5);
  SimClock clock;
  clock.set(1000 * kSec + 123'456'789);  // offset = 900.123456784 s
  CameraConfig cfg;
  cfg.exposure_ns = 4 * kMs;
  Sink sink;
  V4l2Camera cam(cfg, fake, clock, sink.callback());
  ASSERT_TRUE(cam.start().is_ok());
  EXPECT_EQ(cam.health().clock_offset_ns, 900 * kSec + 123'456'784);

  // End-of-frame stamp 100.010250 s: mid-exposure 2 ms earlier.
  FakeCapture eof;
  eof.timestamp_ns = 100 * kSec + 10'250'000;
  ASSERT_TRUE(fake.capture(eof));
  // Start-of-exposure stamp 100.076917 s: mid-exposure 2 ms later.
  FakeCapture soe;
  soe.timestamp_ns = 100 * kSec + 76'917'000;
  soe.timestamp_flags = V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC | V4L2_BUF_FLAG_TSTAMP_SRC_SOE;
  ASSERT_TRUE(fake.capture(soe));
  // A stamp on another clock: the arrival (mission 1000.2 s) as end of frame.
  FakeCapture copy;
  copy.timestamp_ns = 5 * kSec;
  copy.timestamp_flags = V4L2_BUF_FLAG_TIMESTAMP_COPY;
  ASSERT_TRUE(fake.capture(copy));
  clock.set(1000 * kSec + 200'000'000);
  ASSERT_TRUE(cam.poll_once(0));
  ASSERT_EQ(sink.kept.size(), 3u);
  EXPECT_EQ(sink.kept[0].t_sample, static_cast<TimeNs>(1000 * kSec + 131'706'784));
  EXPECT_EQ(sink.kept[1].t_sample, static_cast<TimeNs>(1000 * kSec + 202'373'784));
  EXPECT_EQ(sink.kept[2].t_sample, static_cast<TimeNs>(1000 * kSec + 198'000'000));
  for (const Kept& k : sink.kept) EXPECT_EQ(k.t_publish, static_cast<TimeNs>(1000 * kSec + 200'000'000));
  EXPECT_EQ(cam.health().non_monotonic_stamps, 1u);
  EXPECT_FLOAT_EQ(sink.last_plane.exposure_us(), 4000.0f);
}

// ---- faults --------------------------------------------------------------------------

TEST(V4l2Camera, SequenceGapsCountAsDroppedFrames) {
  FakeV4l2Device fake(fake_with({kGreyFmt}));
  SimClock clock;
  Sink sink;
  V4l2Camera cam({}, fake, clock, sink.callback());
  ASSERT_TRUE(cam.start().is_ok());
  ASSERT_TRUE(fake.capture());  // sequence 0
  FakeCapture gap;
  gap.skip = 3;                 // 1, 2, 3 lost
  ASSERT_TRUE(fake.capture(gap));  // sequence 4
  ASSERT_TRUE(fake.capture());     // sequence 5
  ASSERT_TRUE(cam.poll_once(0));
  ASSERT_EQ(sink.kept.size(), 3u);
  EXPECT_EQ(sink.kept[0].frame_seq, 0u);
  EXPECT_EQ(sink.kept[1].frame_seq, 4u);
  EXPECT_EQ(sink.kept[2].frame_seq, 5u);
  const CameraHealth h = cam.health();
  EXPECT_EQ(h.frames, 3u);
  EXPECT_EQ(h.dropped, 3u);
}

TEST(V4l2Camera, OverrunOfTheRingShowsAsDrops) {
  FakeV4l2Device fake(fake_with({kGreyFmt}));
  SimClock clock;
  Sink sink;
  CameraConfig cfg;
  cfg.buffers = 2;
  V4l2Camera cam(cfg, fake, clock, sink.callback());
  ASSERT_TRUE(cam.start().is_ok());
  EXPECT_TRUE(fake.capture());
  EXPECT_TRUE(fake.capture());
  EXPECT_FALSE(fake.capture());  // no buffer queued: sequence 2 and 3 are lost
  EXPECT_FALSE(fake.capture());
  ASSERT_TRUE(cam.poll_once(0));
  ASSERT_TRUE(fake.capture());  // sequence 4
  ASSERT_TRUE(cam.poll_once(0));
  EXPECT_EQ(cam.health().frames, 3u);
  EXPECT_EQ(cam.health().dropped, 2u);
  EXPECT_EQ(sink.kept.back().frame_seq, 4u);
}

TEST(V4l2Camera, ErrorAndShortFramesAreCountedNotPublished) {
  FakeV4l2Device fake(fake_with({kGreyFmt}));
  SimClock clock;
  Sink sink;
  V4l2Camera cam({}, fake, clock, sink.callback());
  ASSERT_TRUE(cam.start().is_ok());
  FakeCapture bad;
  bad.error = true;
  FakeCapture cut;
  cut.bytesused = 1000;
  ASSERT_TRUE(fake.capture());
  ASSERT_TRUE(fake.capture(bad));
  ASSERT_TRUE(fake.capture(bad));
  ASSERT_TRUE(fake.capture(cut));
  ASSERT_TRUE(cam.poll_once(0));
  ASSERT_TRUE(fake.capture());
  ASSERT_TRUE(cam.poll_once(0));
  const CameraHealth h = cam.health();
  EXPECT_EQ(h.frames, 2u);
  EXPECT_EQ(h.error_frames, 2u);
  EXPECT_EQ(h.short_frames, 1u);
  EXPECT_EQ(h.dropped, 0u);
  ASSERT_EQ(sink.kept.size(), 2u);
  EXPECT_EQ(sink.kept[1].frame_seq, 4u);  // frames_seq counts the frames that were not published
  EXPECT_EQ(fake.queued_count(), 4u);     // every buffer went back
}

TEST(V4l2Camera, CameraThatStopsStreamingIsAFaultUntilFramesResume) {
  FakeV4l2Device fake(fake_with({kGreyFmt}));
  SimClock clock;
  clock.set(10 * kSec);
  Sink sink;
  CameraConfig cfg;
  cfg.stall_timeout_ms = 100;
  cfg.restart_after_timeouts = 2;
  V4l2Camera cam(cfg, fake, clock, sink.callback());
  ASSERT_TRUE(cam.start().is_ok());
  ASSERT_TRUE(fake.capture());
  ASSERT_TRUE(cam.poll_once(0));
  fake.set_delivering(false);

  clock.set(10 * kSec + 90 * kMs);
  ASSERT_TRUE(cam.poll_once(0));
  EXPECT_EQ(cam.health().timeouts, 0u);
  EXPECT_FALSE(cam.health().stalled);

  clock.set(10 * kSec + 101 * kMs);
  ASSERT_TRUE(cam.poll_once(0));
  CameraHealth h = cam.health();
  EXPECT_EQ(h.timeouts, 1u);
  EXPECT_TRUE(h.stalled);
  EXPECT_TRUE(contains(h.last_error_text(), "camera stopped streaming: no frame from /dev/video0 for 100 ms"))
      << h.last_error_text();
  EXPECT_EQ(h.restarts, 0u);

  clock.set(10 * kSec + 202 * kMs);  // second consecutive timeout: STREAMOFF/STREAMON
  ASSERT_TRUE(cam.poll_once(0));
  h = cam.health();
  EXPECT_EQ(h.timeouts, 2u);
  EXPECT_EQ(h.restarts, 1u);
  EXPECT_EQ(fake.streamoff_count(), 1);
  EXPECT_EQ(fake.streamon_count(), 2);
  EXPECT_TRUE(h.stalled);  // the restart alone is not a recovery
  EXPECT_TRUE(h.streaming);

  fake.set_delivering(true);
  ASSERT_TRUE(fake.capture());
  ASSERT_TRUE(cam.poll_once(0));
  h = cam.health();
  EXPECT_FALSE(h.stalled);
  EXPECT_EQ(h.recoveries, 1u);
  EXPECT_EQ(h.frames, 2u);
  EXPECT_EQ(h.dropped, 0u);  // the sequence restarted at 0 with the stream
  EXPECT_EQ(sink.kept.back().frame_seq, 1u);
}

TEST(V4l2Camera, RestartRevivesACameraThatStopped) {
  FakeV4l2Device fake(fake_with({kGreyFmt}));
  fake.set_restart_revives(true);
  SimClock clock;
  Sink sink;
  CameraConfig cfg;
  cfg.stall_timeout_ms = 50;
  cfg.restart_after_timeouts = 1;
  V4l2Camera cam(cfg, fake, clock, sink.callback());
  ASSERT_TRUE(cam.start().is_ok());
  fake.set_delivering(false);
  EXPECT_FALSE(fake.capture());
  clock.set(51 * kMs);
  ASSERT_TRUE(cam.poll_once(0));
  EXPECT_EQ(cam.health().restarts, 1u);
  ASSERT_TRUE(fake.capture());
  ASSERT_TRUE(cam.poll_once(0));
  EXPECT_EQ(cam.health().frames, 1u);
  EXPECT_FALSE(cam.health().stalled);
}

TEST(V4l2Camera, UnpluggedDeviceIsReopened) {
  FakeV4l2Device fake(fake_with({kGreyFmt}));
  SimClock clock;
  Sink sink;
  CameraConfig cfg;
  cfg.stall_timeout_ms = 100;
  V4l2Camera cam(cfg, fake, clock, sink.callback());
  ASSERT_TRUE(cam.start().is_ok());
  ASSERT_TRUE(fake.capture());
  ASSERT_TRUE(cam.poll_once(0));
  fake.unplug();
  ASSERT_TRUE(cam.poll_once(0));
  CameraHealth h = cam.health();
  EXPECT_TRUE(h.device_lost);
  EXPECT_FALSE(h.streaming);
  EXPECT_TRUE(contains(h.last_error_text(), "/dev/video0: poll: No such device")) << h.last_error_text();
  EXPECT_EQ(fake.mapped_count(), 0);
  EXPECT_FALSE(fake.is_open());

  clock.set(150 * kMs);
  ASSERT_TRUE(cam.poll_once(0));  // still unplugged: the attempt fails
  EXPECT_EQ(cam.health().start_failures, 1u);
  EXPECT_TRUE(contains(cam.health().last_error_text(), "no such device /dev/video0"));
  fake.replug();
  clock.set(200 * kMs);
  ASSERT_TRUE(cam.poll_once(0));  // before the next attempt
  EXPECT_FALSE(cam.streaming());
  clock.set(251 * kMs);
  ASSERT_TRUE(cam.poll_once(0));
  EXPECT_TRUE(cam.streaming());
  ASSERT_TRUE(fake.capture());
  ASSERT_TRUE(cam.poll_once(0));
  h = cam.health();
  EXPECT_EQ(h.reconnects, 1u);
  EXPECT_FALSE(h.device_lost);
  EXPECT_FALSE(h.stalled);
  EXPECT_EQ(h.frames, 2u);
  EXPECT_EQ(sink.kept.back().frame_seq, 1u);
}

TEST(V4l2Camera, SteadyStateReadLoopDoesNotAllocate) {
  FakeDeviceConfig fcfg = fake_with({kYuyvFmt});
  fcfg.row_padding_bytes = 16;
  FakeV4l2Device fake(fcfg);
  SimClock clock;
  std::uint64_t frames = 0;
  std::uint32_t checksum = 0;
  V4l2Camera cam({}, fake, clock, [&](const msg::Image& m) {
    ++frames;
    checksum += m.plane().data()[static_cast<std::size_t>(frames % 400)];
  });
  ASSERT_TRUE(cam.start().is_ok());
  for (int i = 0; i < 5; ++i) {  // warm-up
    ASSERT_TRUE(fake.capture());
    ASSERT_TRUE(cam.poll_once(0));
  }
  std::uint64_t allocations = 0;
  {
    test::AllocationScope scope;
    for (int i = 0; i < 50; ++i) {
      FakeCapture c;
      c.skip = i % 10 == 0 ? 1 : 0;  // drops, too
      c.error = i % 13 == 0;
      static_cast<void>(fake.capture(c));
      clock.set(clock.now_ns() + 66 * kNsPerMs);
      if (!cam.poll_once(0)) break;
    }
    allocations = scope.allocations();
  }
  EXPECT_EQ(allocations, 0u);
  {
    test::AllocationScope control;  // the hook is live in this binary
    std::vector<std::uint8_t> v(64);
    EXPECT_GT(control.allocations(), 0u);
    checksum += v[0];
  }
  EXPECT_EQ(frames, 5u + 50u - 4u);  // i = 0, 13, 26, 39 are error frames
  EXPECT_EQ(cam.health().dropped, 5u);
  EXPECT_GT(checksum, 0u);
}

TEST(V4l2Camera, RunsOnItsThreadWhileFramesArrive) {
  FakeV4l2Device fake(fake_with({kGreyFmt}));
  SteadyClock clock;
  Sink sink;
  V4l2Camera cam({}, fake, clock, sink.callback(false));
  std::thread driver([&] { cam.run(); });
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (sink.size() < 20 && std::chrono::steady_clock::now() < end) {
    static_cast<void>(fake.capture());
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  cam.request_stop();
  driver.join();
  EXPECT_GE(sink.size(), 20u);
  EXPECT_FALSE(fake.is_open());
  EXPECT_EQ(fake.mapped_count(), 0);
  EXPECT_EQ(cam.health().reconnects, 0u);
}

// ---- the real seam -------------------------------------------------------------------

TEST(LinuxV4l2Device, MissingNodeGivesAClearError) {
  struct stat st_buf {};
  if (::stat("/dev/video99", &st_buf) == 0) GTEST_SKIP() << "/dev/video99 exists on this machine";
  LinuxV4l2Device dev;
  SimClock clock;
  CameraConfig cfg;
  cfg.device = "/dev/video99";
  V4l2Camera cam(cfg, dev, clock, nullptr);
  const Status st = cam.start();
  EXPECT_EQ(st.code(), ErrorCode::kNotFound);
  EXPECT_TRUE(contains(st.message(), "no such device /dev/video99")) << st.message();
  EXPECT_FALSE(dev.is_open());
}

TEST(LinuxV4l2Device, NodeThatIsNotV4l2IsRefused) {
  LinuxV4l2Device dev;
  SimClock clock;
  CameraConfig cfg;
  cfg.device = "/dev/null";
  V4l2Camera cam(cfg, dev, clock, nullptr);
  const Status st = cam.open();
  EXPECT_EQ(st.code(), ErrorCode::kUnsupported);
  EXPECT_TRUE(contains(st.message(), "/dev/null is not a V4L2 device")) << st.message();
  EXPECT_FALSE(dev.is_open());
}

TEST(LinuxV4l2Device, MonotonicClockAdvances) {
  LinuxV4l2Device dev;
  const std::int64_t a = dev.monotonic_now_ns();
  std::this_thread::sleep_for(std::chrono::milliseconds(2));
  EXPECT_GE(dev.monotonic_now_ns() - a, 2 * kMs);
}

// Needs a capture device at /dev/video0; skipped where there is none.
TEST(LinuxV4l2Device, StreamsFromARealCamera) {
  struct stat st_buf {};
  if (::stat("/dev/video0", &st_buf) != 0) GTEST_SKIP() << "no V4L2 device at /dev/video0 on this machine";
  LinuxV4l2Device dev;
  SteadyClock clock;
  std::uint64_t frames = 0;
  TimeNs last_sample = 0;
  V4l2Camera cam({}, dev, clock, [&](const msg::Image& m) {
    ++frames;
    last_sample = m.timestamp_sample();
  });
  const Status st = cam.start();
  if (!st.is_ok() && st.code() != ErrorCode::kIo) GTEST_SKIP() << "/dev/video0 is not usable here: " << st.message();
  ASSERT_TRUE(st.is_ok()) << st.message();
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (frames < 3 && std::chrono::steady_clock::now() < end) ASSERT_TRUE(cam.poll_once(100));
  EXPECT_GE(frames, 3u) << describe(cam.format());
  EXPECT_LE(last_sample, clock.now_ns());
  EXPECT_GT(last_sample + 5 * kNsPerSecond, clock.now_ns());
  cam.stop();
}

// ---- URI and config ------------------------------------------------------------------

TEST(V4l2Uri, ParsesDeviceAndKeys) {
  auto c = parse_uri("v4l2:///dev/video2?width=1280&height=960&fps=7.5&buffers=6");
  ASSERT_TRUE(c.is_ok()) << c.status().message();
  EXPECT_EQ(c->device, "/dev/video2");
  EXPECT_EQ(c->width_px, 1280u);
  EXPECT_EQ(c->height_px, 960u);
  EXPECT_DOUBLE_EQ(c->fps, 7.5);
  EXPECT_EQ(c->buffers, 6u);

  CameraConfig base;
  base.width_px = 320;
  base.exposure_ns = 5;
  auto d = parse_uri("v4l2:///dev/v4l/by-id/usb-cam-video-index0", base);
  ASSERT_TRUE(d.is_ok());
  EXPECT_EQ(d->device, "/dev/v4l/by-id/usb-cam-video-index0");
  EXPECT_EQ(d->width_px, 320u);
  EXPECT_EQ(d->exposure_ns, 5);
}

TEST(V4l2Uri, BadInputNamesTheProblem) {
  const auto message = [](std::string_view uri) {
    auto r = parse_uri(uri);
    EXPECT_FALSE(r.is_ok()) << uri;
    if (!r.is_ok()) {
      EXPECT_EQ(r.status().code(), ErrorCode::kInvalidArgument);
    }
    return r.is_ok() ? std::string() : r.status().message();
  };
  EXPECT_TRUE(contains(message("v4l2:///dev/video0?widht=640"), "unknown key 'widht'"));
  EXPECT_TRUE(contains(message("v4l2:///dev/video0?width=640&fps=fast"), "key 'fps': 'fast' is not a number"));
  EXPECT_TRUE(contains(message("v4l2:///dev/video0?height=48x"), "key 'height': '48x' is not an integer"));
  EXPECT_TRUE(contains(message("v4l2:///dev/video0?width=99999"), "key 'width' = 99999 is outside [16, 4096] px"));
  EXPECT_TRUE(contains(message("v4l2:///dev/video0?buffers=1"), "key 'buffers' = 1 is outside [2, 32]"));
  EXPECT_TRUE(contains(message("v4l2:///dev/video0?fps=10&fps=20"), "key 'fps' given twice"));
  EXPECT_TRUE(contains(message("v4l2:///dev/video0?width"), "key 'width' has no value"));
  EXPECT_TRUE(contains(message("v4l2:///dev/video0?width=640&"), "empty parameter"));
  EXPECT_TRUE(contains(message("v4l2://dev/video0"), "expected a device path"));
  EXPECT_TRUE(contains(message("/dev/video0"), "expected the scheme v4l2://"));
}

TEST(V4l2Config, SectionDefaultsAndValues) {
  EXPECT_TRUE(config::Config::validate_specs("v4l2_camera", kCameraParams).is_ok());
  auto defaults = V4l2Camera::config_from(config::Config::empty());
  ASSERT_TRUE(defaults.is_ok()) << defaults.status().message();
  EXPECT_EQ(defaults->device, "/dev/video0");
  EXPECT_EQ(defaults->width_px, 640u);
  EXPECT_EQ(defaults->buffers, 4u);
  EXPECT_EQ(defaults->preference.size(), kPixelFormatCount);
  EXPECT_EQ(defaults->preference.front(), PixelFormat::kSrggb8);
  EXPECT_EQ(defaults->camera_frame, msg::FRAME_CAMERA_LEFT);

  auto cfg = config::Config::load_string(
      "v4l2_camera:\n"
      "  device: /dev/video3\n"
      "  width: 1024\n"
      "  height: 768\n"
      "  fps: 7.5\n"
      "  buffers: 8\n"
      "  pixel_format: [GREY, YUYV]\n"
      "  frame_id: right\n"
      "  stall_timeout_ms: 500\n"
      "  restart_after_timeouts: 0\n"
      "  exposure_ns: 2000000\n");
  ASSERT_TRUE(cfg.is_ok()) << cfg.status().message();
  auto c = V4l2Camera::config_from(*cfg);
  ASSERT_TRUE(c.is_ok()) << c.status().message();
  EXPECT_EQ(c->device, "/dev/video3");
  EXPECT_EQ(c->width_px, 1024u);
  EXPECT_EQ(c->height_px, 768u);
  EXPECT_DOUBLE_EQ(c->fps, 7.5);
  EXPECT_EQ(c->buffers, 8u);
  ASSERT_EQ(c->preference.size(), 2u);
  EXPECT_EQ(c->preference[0], PixelFormat::kGrey);
  EXPECT_EQ(c->preference[1], PixelFormat::kYuyv);
  EXPECT_EQ(c->camera_frame, msg::FRAME_CAMERA_RIGHT);
  EXPECT_EQ(c->stall_timeout_ms, 500);
  EXPECT_EQ(c->restart_after_timeouts, 0);
  EXPECT_EQ(c->exposure_ns, 2'000'000);

  auto mono = config::Config::load_string("v4l2_camera:\n  frame_id: mono\n");
  ASSERT_TRUE(mono.is_ok());
  EXPECT_EQ(V4l2Camera::config_from(*mono)->camera_frame, msg::FRAME_CAMERA_LEFT);
}

TEST(V4l2Config, BadValuesAreConfigErrors) {
  auto bad_format = config::Config::load_string("v4l2_camera:\n  pixel_format: [GREY, MJPG]\n");
  ASSERT_TRUE(bad_format.is_ok());
  auto r = V4l2Camera::config_from(*bad_format);
  ASSERT_FALSE(r.is_ok());
  EXPECT_EQ(r.status().code(), ErrorCode::kConfig);
  EXPECT_TRUE(contains(r.status().message(), "v4l2_camera.pixel_format")) << r.status().message();

  auto twice = config::Config::load_string("v4l2_camera:\n  pixel_format: [GREY, GREY]\n");
  ASSERT_TRUE(twice.is_ok());
  r = V4l2Camera::config_from(*twice);
  ASSERT_FALSE(r.is_ok());
  EXPECT_TRUE(contains(r.status().message(), "lists GREY twice")) << r.status().message();

  auto buffers = config::Config::load_string("v4l2_camera:\n  buffers: 64\n");
  ASSERT_TRUE(buffers.is_ok());
  r = V4l2Camera::config_from(*buffers);
  ASSERT_FALSE(r.is_ok());
  EXPECT_TRUE(contains(r.status().message(), "v4l2_camera.buffers")) << r.status().message();
}

}  // namespace
}  // namespace rivermap::drivers::v4l2_camera

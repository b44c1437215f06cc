// rivermap fly: drivers -> modules -> DDS at real time.
//
// The module graph runs on the flight runtime's threads, exactly as in
// `rivermap run --realtime`; instead of a recording's player, the drivers
// named in the config's `fly` section publish the sensor topics. Topics no
// driver provides (IMU, GPS, a pose) may be replayed from a recording in
// step with the drivers (hardware in the loop). Outputs are recorded from
// DDS into DIR/outputs.mcap and summarised in DIR/summary.json, with each
// driver's counters as notes.
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "drivers/aravis_camera/aravis_api.hpp"
#include "drivers/aravis_camera/aravis_camera.hpp"
#include "drivers/aravis_camera/stereo_pair.hpp"
#include "drivers/gpio_encoder/gpio_encoder_driver.hpp"
#include "drivers/gpio_encoder/line_source.hpp"
#include "drivers/hokuyo/hokuyo_driver.hpp"
#include "drivers/v4l2_camera/v4l2_camera.hpp"
#include "drivers/v4l2_camera/v4l2_device.hpp"
#include "image.h"
#include "encoder.h"
#include "idl/topics.hpp"
#include "laser_scan.h"
#include "modules/registry.hpp"
#include "platform/config/config.hpp"
#include "platform/dds/dds.hpp"
#include "platform/record/recording.hpp"
#include "platform/runtime/replay_scheduler.hpp"
#include "tools/motor_emulator/motor_line_source.hpp"
#include "tools/rivermap/cli.hpp"
#include "tools/rivermap/device_uri.hpp"
#include "tools/rivermap/run_session.hpp"

namespace rivermap::cli {

namespace {

constexpr const char* kFlyHelp = R"(usage: rivermap fly --config FILE [--duration S] [--out DIR] [--check]

Runs the module graph at real time on the flight runtime's threads over DDS,
fed by the drivers the config names (section `fly`):
  laser:          scip+serial:///dev/ttyACM0 | scip+tcp://HOST:PORT   (Hokuyo)
  encoder:        gpiod://CHIP?a=N&b=N&index=N[&laser_sync=N&camera_strobe=N&cpr=N]
                  | gpiod+sim://?...  (the motor emulator, for machines without a gpiochip)
  stereo_left, stereo_right:  aravis://IP | aravis://DEVICE-ID   the stereo pair on one trigger
  camera:         aravis://... | v4l2:///dev/video0   a single camera (rt/sensors/camera/image)
  replay:         FILE.mcap   topics no driver provides, at their log times
  replay_topics:  [rt/sensors/imu, ...]   which of its topics (default: none)
  duration_s:     how long to fly (0 = until SIGINT/SIGTERM)
The laser scans' sweep angles come from the encoder (interpolated at the
scan's first and last step); its sync pulses stamp the scans when the
`hokuyo.use_sync_pulse` key says so, and camera frames take the time of the
camera strobe nearest their stamp (fly.camera_strobe_offset_ns,
fly.camera_strobe_tolerance_ms) when the encoder URI wires camera_strobe. Module, `hokuyo`, `gpio_encoder` and
`dds` sections configure the rest. Example: tools/rivermap/fly_example.yaml.
options:
  --config FILE    the YAML config (required)
  --duration S     overrides fly.duration_s
  --out DIR        output directory (default ./rivermap-fly)
  --check          validate the config (every section and key, the device
                   URIs, the modules' configure) without opening a device
Cameras take the `aravis_camera` / `v4l2_camera` sections as defaults and
their URI's query keys on top (aravis://Fake_1 opens Aravis' in-process fake).
Exit 0 after a clean flight, 4 on a bad config, 5 when a device cannot be
started (the message names it), 1 when a driver or module failed in flight.
)";

constexpr double kMaxDuration_s = 24 * 3600.0;
constexpr int kDriverPollMs = 50;
constexpr TimeNs kFlyEpochNs = kNsPerSecond;  // the mission clock's reading at start without a replay
constexpr std::size_t kMaxReplayTopics = 32;

inline constexpr std::array<config::ParamSpec, 10> kFlyParams{{
    {.key = "laser", .type = config::ParamType::kString, .unit = "", .default_value = "",
     .description = "Hokuyo URI: scip+serial:///dev/ttyACM0 or scip+tcp://HOST:PORT (empty = no laser)"},
    {.key = "encoder", .type = config::ParamType::kString, .unit = "", .default_value = "",
     .description = "Sweep encoder URI: gpiod://CHIP?a=..&b=..&index=.. or gpiod+sim://?... (empty = none)"},
    {.key = "stereo_left", .type = config::ParamType::kString, .unit = "", .default_value = "",
     .description = "Left camera of the stereo pair: aravis://IP or aravis://DEVICE-ID (empty = no pair)"},
    {.key = "stereo_right", .type = config::ParamType::kString, .unit = "", .default_value = "",
     .description = "Right camera of the stereo pair (with stereo_left)"},
    {.key = "camera", .type = config::ParamType::kString, .unit = "", .default_value = "",
     .description = "A single camera: aravis://... or v4l2:///dev/videoN (empty = none)"},
    {.key = "replay", .type = config::ParamType::kString, .unit = "", .default_value = "",
     .description = "A recording whose replay_topics are played in step with the drivers (empty = none)"},
    {.key = "replay_topics", .type = config::ParamType::kStringList, .unit = "", .default_value = "[]",
     .max_len = kMaxReplayTopics, .description = "Topics of the replay to publish (e.g. rt/sensors/imu, rt/gt/pose)"},
    {.key = "camera_strobe_offset_ns", .type = config::ParamType::kInt, .unit = "ns", .default_value = "0",
     .min = -100e6, .max = 100e6, .description = "Mid-exposure minus the camera strobe's rising edge"},
    {.key = "camera_strobe_tolerance_ms", .type = config::ParamType::kDouble, .unit = "ms", .default_value = "20",
     .min = 0.1, .max = 1000, .description = "A frame within this of a strobe takes the strobe's time"},
    {.key = "duration_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "0", .min = 0,
     .max = kMaxDuration_s, .description = "Flight length; 0 = until SIGINT or SIGTERM"},
}};

volatile std::sig_atomic_t g_stop_signal = 0;
void on_stop_signal(int) { g_stop_signal = 1; }

struct FlyConfig {
  std::string laser, encoder, stereo_left, stereo_right, camera, replay;
  std::vector<msgs::TopicId> replay_topics;
  double duration_s = 0;
  std::int64_t strobe_offset_ns = 0;
  std::int64_t strobe_tolerance_ns = 0;
};

Result<FlyConfig> fly_config_from(const config::Config& cfg) {
  auto s = cfg.section("fly", kFlyParams);
  if (!s) return s.status();
  FlyConfig f;
  f.laser = s->get_string("laser");
  f.encoder = s->get_string("encoder");
  f.replay = s->get_string("replay");
  f.stereo_left = s->get_string("stereo_left");
  f.stereo_right = s->get_string("stereo_right");
  f.camera = s->get_string("camera");
  if (f.stereo_left.empty() != f.stereo_right.empty()) {
    return Status(ErrorCode::kConfig, cfg.origin() + ": fly.stereo_left and fly.stereo_right go together");
  }
  f.duration_s = s->get_double("duration_s");
  f.strobe_offset_ns = s->get_int("camera_strobe_offset_ns");
  f.strobe_tolerance_ns = static_cast<std::int64_t>(s->get_double("camera_strobe_tolerance_ms") * 1e6);
  for (const std::string& name : s->get_strings("replay_topics")) {
    const msgs::TopicInfo* t = msgs::find_topic(name);
    if (t == nullptr) return Status(ErrorCode::kConfig, cfg.origin() + ": fly.replay_topics: unknown topic '" + name + "'");
    f.replay_topics.push_back(t->id);
  }
  if (!f.replay_topics.empty() && f.replay.empty()) {
    return Status(ErrorCode::kConfig, cfg.origin() + ": fly.replay_topics needs fly.replay (a recording)");
  }
  if (f.laser.empty() && f.encoder.empty() && f.stereo_left.empty() && f.camera.empty() && f.replay.empty()) {
    return Status(ErrorCode::kConfig,
                  cfg.origin() + ": fly: no device (laser, encoder, stereo_*, camera) and no replay: nothing to fly with");
  }
  return f;
}

// The drivers of one flight, each on its own thread, publishing onto DDS.
class DriverFeed final : public FlightFeed {
 public:
  DriverFeed(const config::Config& cfg, const FlyConfig& fly, record::McapInput* replay)
      : cfg_(cfg), fly_(fly), replay_input_(replay), strobe_(fly.strobe_offset_ns, fly.strobe_tolerance_ns) {}

  // Everything that can be refused is checked here, before any thread runs.
  Status open_devices() {
    if (!fly_.laser.empty()) {
      Result<drivers::hokuyo::DriverConfig> base = drivers::hokuyo::HokuyoDriver::config_from(cfg_);
      if (!base) return base.status();
      Result<UriParts> parts = split_uri(fly_.laser);
      if (!parts) return Status(ErrorCode::kConfig, "fly.laser: " + parts.status().message());
      Result<ScipDevice> dev = make_scip_device(fly_.laser, *parts, *base);
      if (!dev) return Status(ErrorCode::kConfig, "fly.laser: " + dev.status().message());
      laser_dev_ = std::move(*dev);
    }
    if (!fly_.encoder.empty()) {
      Result<drivers::gpio_encoder::DriverConfig> base =
          drivers::gpio_encoder::GpioEncoderDriver::config_from(cfg_, /*lines_required=*/false);
      if (!base) return base.status();
      if (fly_.encoder.rfind("gpiod+sim://", 0) == 0) {
        Result<tools::motor_emulator::MotorConfig> mc = tools::motor_emulator::parse_motor_uri(fly_.encoder);
        if (!mc) return Status(ErrorCode::kConfig, "fly.encoder: " + mc.status().message());
        encoder_cfg_ = tools::motor_emulator::driver_config(*mc, *base);
        line_source_ = std::make_unique<tools::motor_emulator::MotorLineSource>(*mc);
      } else {
        Result<drivers::gpio_encoder::DriverConfig> c = drivers::gpio_encoder::parse_gpiod_uri(fly_.encoder, *base);
        if (!c) return Status(ErrorCode::kConfig, "fly.encoder: " + c.status().message());
        encoder_cfg_ = *c;
        line_source_ = std::make_unique<drivers::gpio_encoder::GpiodLineSource>(encoder_cfg_.chip);
      }
    }
    if (!fly_.stereo_left.empty() || (!fly_.camera.empty() && fly_.camera.rfind("aravis://", 0) == 0)) {
      namespace arv = drivers::aravis_camera;
      Result<arv::CameraConfig> base = arv::AravisCameraDriver::config_from(cfg_);
      if (!base) return base.status();
      bool any_fake = false, all_fake = true;
      auto parse = [&](const char* key, const std::string& uri) -> Result<arv::CameraConfig> {
        Result<arv::CameraConfig> c = arv::parse_uri(uri, *base);
        if (!c) return Status(ErrorCode::kConfig, std::string("fly.") + key + ": " + c.status().message());
        const bool fake = c->device.rfind("Fake", 0) == 0;
        any_fake = any_fake || fake;
        all_fake = all_fake && fake;
        return c;
      };
      if (!fly_.stereo_left.empty()) {
        Result<arv::CameraConfig> l = parse("stereo_left", fly_.stereo_left);
        if (!l) return l.status();
        Result<arv::CameraConfig> r = parse("stereo_right", fly_.stereo_right);
        if (!r) return r.status();
        stereo_cfg_ = arv::StereoConfig{*l, *r, 0};
        stereo_cfg_->left.camera_frame = msg::FRAME_CAMERA_LEFT;
        stereo_cfg_->right.camera_frame = msg::FRAME_CAMERA_RIGHT;
        stereo_api_left_ = std::make_unique<arv::AravisCameraApi>();
        stereo_api_right_ = std::make_unique<arv::AravisCameraApi>();
      }
      if (!fly_.camera.empty()) {
        Result<arv::CameraConfig> c = parse("camera", fly_.camera);
        if (!c) return c.status();
        aravis_cfg_ = *c;
        aravis_api_ = std::make_unique<arv::AravisCameraApi>();
      }
      // Aravis' in-process fake cameras (device ids Fake_*) need its Fake
      // interface; with fakes only, GigE and USB3 stay off, so that no
      // discovery packet leaves the machine.
      if (any_fake) arv::set_aravis_interfaces({.gige = !all_fake, .usb3 = !all_fake, .fake = true});
    } else if (!fly_.camera.empty()) {
      namespace v4l = drivers::v4l2_camera;
      if (fly_.camera.rfind("v4l2://", 0) != 0) {
        return Status(ErrorCode::kConfig, "fly.camera: '" + fly_.camera + "' is neither aravis:// nor v4l2://");
      }
      Result<v4l::CameraConfig> base = v4l::V4l2Camera::config_from(cfg_);
      if (!base) return base.status();
      Result<v4l::CameraConfig> c = v4l::parse_uri(fly_.camera, *base);
      if (!c) return Status(ErrorCode::kConfig, "fly.camera: " + c.status().message());
      v4l2_cfg_ = *c;
      v4l2_device_ = std::make_unique<v4l::LinuxV4l2Device>();
    }
    return Status::ok();
  }

  Status prepare(dds::Participant& participant, const std::vector<msgs::TopicId>& inputs) override {
    for (msgs::TopicId id : {msgs::TopicId::laser_scan, msgs::TopicId::sweep_encoder, msgs::TopicId::sync_pulse,
                             msgs::TopicId::stereo_image, msgs::TopicId::camera_image}) {
      if (Status st = participant.ensure_writer(id); !st) return st;
    }
    if (replay_input_ != nullptr) {
      replay_feed_ = std::make_unique<RecordingFeed>(*replay_input_, false, fly_.replay_topics);
      if (Status st = replay_feed_->prepare(participant, inputs); !st) return st;
    }
    return Status::ok();
  }

  // Starts the devices (a refusal is a device error: the session stops and
  // the command exits 5), runs the flight, stops and joins every driver.
  Status pump(dds::Participant& participant, const SteadyClock& clock, RunReport& r) override {
    std::atomic<std::uint64_t> published{0}, publish_failures{0};
    auto publish = [&](msgs::TopicId id, const void* m) {
      if (participant.publish(id, m)) {
        published.fetch_add(1, std::memory_order_relaxed);
      } else {
        publish_failures.fetch_add(1, std::memory_order_relaxed);
      }
    };
    std::unique_ptr<drivers::gpio_encoder::GpioEncoderDriver> encoder;
    if (line_source_) {
      encoder = std::make_unique<drivers::gpio_encoder::GpioEncoderDriver>(
          encoder_cfg_, *line_source_, clock,
          [&](const msg::EncoderAngle& a) { publish(msgs::TopicId::sweep_encoder, &a); },
          [&](const msg::SyncPulse& p) {
            publish(msgs::TopicId::sync_pulse, &p);
            if (laser_ && p.source() == msg::SYNC_SOURCE_LASER) laser_->set_sync_pulse(p.timestamp_sample());
            if (p.source() == msg::SYNC_SOURCE_CAMERA) strobe_.on_pulse(p.timestamp_sample());
          });
      if (Status st = encoder->start(); !st) {
        device_error_ = true;
        return Status(st.code(), "fly.encoder " + fly_.encoder + ": " + st.message());
      }
    }
    if (laser_dev_.transport) {
      msg::LaserScan* scratch = &laser_scratch_;
      laser_ = std::make_unique<drivers::hokuyo::HokuyoDriver>(
          laser_dev_.config, *laser_dev_.transport, clock, [&, scratch](const msg::LaserScan& s) {
            if (!encoder) {
              publish(msgs::TopicId::laser_scan, &s);
              return;
            }
            // The sweep angles at the first and the last step, from the encoder.
            *scratch = s;
            const TimeNs t0 = s.timestamp_sample();
            const TimeNs t1 = t0 + static_cast<TimeNs>(s.time_increment_ns()) *
                                       (s.ranges_m().empty() ? 0 : s.ranges_m().size() - 1);
            scratch->sweep_angle_start_rad(static_cast<float>(encoder->angle_at(t0)));
            scratch->sweep_angle_end_rad(static_cast<float>(encoder->angle_at(t1)));
            publish(msgs::TopicId::laser_scan, scratch);
          });
      if (Status st = laser_->connect(); !st) {
        device_error_ = true;
        if (encoder) encoder->stop();
        return Status(ErrorCode::kUnavailable,
                      "fly.laser: cannot start the Hokuyo at " + laser_dev_.transport->name() + ": " + st.message());
      }
    }
    namespace arv = drivers::aravis_camera;
    namespace v4l = drivers::v4l2_camera;
    // Camera frames take the strobe's time when the encoder wires the strobe line.
    const bool strobe_line = encoder && encoder_cfg_.line_camera_strobe >= 0;
    auto publish_image = [&](const msg::Image& im) {
      if (!strobe_line) {
        publish(msgs::TopicId::camera_image, &im);
        return;
      }
      image_scratch_ = im;
      image_scratch_.timestamp_sample(strobe_.correct(im.timestamp_sample()));
      publish(msgs::TopicId::camera_image, &image_scratch_);
    };
    auto stop_started = [&] {
      if (laser_) laser_->stop();
      if (encoder) encoder->stop();
    };
    std::unique_ptr<arv::StereoPair> stereo;
    if (stereo_cfg_) {
      stereo = std::make_unique<arv::StereoPair>(*stereo_cfg_, *stereo_api_left_, *stereo_api_right_, clock,
                                                 [&](const msg::StereoImage& p) {
                                                   if (!strobe_line) {
                                                     publish(msgs::TopicId::stereo_image, &p);
                                                     return;
                                                   }
                                                   stereo_scratch_ = p;  // capacity kept: no allocation after the first
                                                   stereo_scratch_.timestamp_sample(strobe_.correct(p.timestamp_sample()));
                                                   publish(msgs::TopicId::stereo_image, &stereo_scratch_);
                                                 });
      if (Status st = stereo->connect(); !st) {
        device_error_ = true;
        stop_started();
        return Status(ErrorCode::kUnavailable, "fly.stereo_left/right: " + st.message());
      }
    }
    std::unique_ptr<arv::AravisCameraDriver> aravis_cam;
    std::unique_ptr<v4l::V4l2Camera> v4l2_cam;
    if (aravis_cfg_) {
      aravis_cam = std::make_unique<arv::AravisCameraDriver>(
          *aravis_cfg_, *aravis_api_, clock,
          [&](const msg::Image& im, const arv::FrameMeta&) { publish_image(im); });
      if (Status st = aravis_cam->connect(); !st) {
        device_error_ = true;
        if (stereo) stereo->stop();
        stop_started();
        return Status(ErrorCode::kUnavailable, "fly.camera " + fly_.camera + ": " + st.message());
      }
    } else if (v4l2_cfg_) {
      v4l2_cam = std::make_unique<v4l::V4l2Camera>(*v4l2_cfg_, *v4l2_device_, clock,
                                                   [&](const msg::Image& im) { publish_image(im); });
      Status st = v4l2_cam->open();
      if (st) st = v4l2_cam->start();
      if (!st) {
        device_error_ = true;
        if (stereo) stereo->stop();
        stop_started();
        return Status(ErrorCode::kUnavailable, "fly.camera " + fly_.camera + ": " + st.message());
      }
    }
    // Each driver on its thread at the drivers' priority, above the modules
    // (flight::enter_driver_priority; refused without CAP_SYS_NICE, which the
    // runtime's note already reports).
    std::vector<std::thread> threads;
    auto driver_thread = [&threads](auto&& run) {
      threads.emplace_back([run] {
        (void)flight::enter_driver_priority();
        run();
      });
    };
    if (encoder) driver_thread([&] { encoder->run(); });
    if (laser_) driver_thread([&] { laser_->run(); });
    if (stereo) driver_thread([&] { stereo->run(); });
    if (aravis_cam) driver_thread([&] { aravis_cam->run(); });
    if (v4l2_cam) driver_thread([&] { v4l2_cam->run(); });
    Status replay_status;
    std::atomic<bool> replay_done{false};
    RunReport replay_report;
    if (replay_feed_) {
      threads.emplace_back([&] {
        replay_status = replay_feed_->pump(participant, clock, replay_report);
        replay_done = true;
      });
    }

    // Fly until the duration, a signal, or (replay only) the end of the replay.
    g_stop_signal = 0;
    std::signal(SIGINT, on_stop_signal);
    std::signal(SIGTERM, on_stop_signal);
    const TimeNs end_ns = fly_.duration_s > 0 ? clock.now_ns() + static_cast<TimeNs>(fly_.duration_s * 1e9) : 0;
    const bool replay_only = !encoder && !laser_ && !stereo && !aravis_cam && !v4l2_cam;
    while (g_stop_signal == 0 && (end_ns == 0 || clock.now_ns() < end_ns) && !(replay_only && replay_done)) {
      clock.sleep_until(clock.now_ns() + static_cast<TimeNs>(kDriverPollMs) * kNsPerMs);
    }
    std::signal(SIGINT, SIG_DFL);
    std::signal(SIGTERM, SIG_DFL);
    if (replay_feed_) replay_feed_->request_stop();
    if (laser_) laser_->request_stop();
    if (encoder) encoder->request_stop();
    if (stereo) stereo->request_stop();
    if (aravis_cam) aravis_cam->request_stop();
    if (v4l2_cam) v4l2_cam->request_stop();
    for (std::thread& t : threads) t.join();

    r.inputs_delivered = published.load() + replay_report.inputs_delivered;
    r.inputs_skipped = replay_report.inputs_skipped;
    r.inputs_corrupt = replay_report.inputs_corrupt;
    if (laser_) {
      const drivers::hokuyo::DriverHealth h = laser_->health();
      std::string note = "laser " + fly_.laser + ": " + std::to_string(h.scans) + " scans, " +
                         std::to_string(h.connects) + " connects";
      for (std::size_t k = 0; k < h.errors.size(); ++k) {
        if (h.errors[k] > 0) {
          note += ", " + std::string(drivers::hokuyo::error_kind_name(static_cast<drivers::hokuyo::ErrorKind>(k))) +
                  " " + std::to_string(h.errors[k]);
        }
      }
      if (!h.last_error_text().empty()) note += "; last error: " + std::string(h.last_error_text());
      notes_.push_back(note);
    }
    if (encoder) {
      const drivers::gpio_encoder::DriverHealth h = encoder->health();
      notes_.push_back("encoder " + fly_.encoder + ": " + std::to_string(h.edges) + " edges, " +
                       std::to_string(h.index_pulses) + " index pulses, " + std::to_string(h.illegal_transitions) +
                       " missed, " + std::to_string(h.stalls) + " stalls, " + std::to_string(h.laser_pulses) +
                       " laser sync, " + std::to_string(h.camera_pulses) + " camera strobes" +
                       (h.last_error_text().empty() ? "" : "; last error: " + std::string(h.last_error_text())));
    }
    auto camera_note = [](const std::string& what, const arv::CameraHealth& h) {
      return what + ": " + std::to_string(h.frames) + " frames, " + std::to_string(h.incomplete) + " incomplete, " +
             std::to_string(h.timeouts) + " timeouts, " + std::to_string(h.devices_lost) + " lost" +
             (h.last_error_text().empty() ? "" : "; last error: " + std::string(h.last_error_text()));
    };
    if (stereo) {
      const arv::StereoHealth h = stereo->health();
      notes_.push_back("stereo " + fly_.stereo_left + " + " + fly_.stereo_right + ": " + std::to_string(h.pairs) +
                       " pairs, unmatched " + std::to_string(h.unmatched_left) + " left / " +
                       std::to_string(h.unmatched_right) + " right");
      notes_.push_back(camera_note("stereo left", h.left));
      notes_.push_back(camera_note("stereo right", h.right));
    }
    if (aravis_cam) notes_.push_back(camera_note("camera " + fly_.camera, aravis_cam->health()));
    if (v4l2_cam) {
      const v4l::CameraHealth h = v4l2_cam->health();
      notes_.push_back("camera " + fly_.camera + ": " + std::to_string(h.frames) + " frames, " +
                       std::to_string(h.dropped) + " dropped, " + std::to_string(h.timeouts) + " timeouts" +
                       (h.last_error_text().empty() ? "" : "; last error: " + std::string(h.last_error_text())));
    }
    if (strobe_line && (stereo || aravis_cam || v4l2_cam)) {
      notes_.push_back("camera strobe: " + std::to_string(strobe_.matched()) + " frames re-stamped, " +
                       std::to_string(strobe_.missed()) + " without a strobe within tolerance");
    }
    if (publish_failures.load() > 0) notes_.push_back(std::to_string(publish_failures.load()) + " DDS publish failures");
    return replay_status;
  }

  bool device_error() const { return device_error_; }
  const std::vector<std::string>& notes() const { return notes_; }

 private:
  const config::Config& cfg_;
  const FlyConfig& fly_;
  record::McapInput* replay_input_;
  ScipDevice laser_dev_;
  drivers::gpio_encoder::DriverConfig encoder_cfg_;
  std::unique_ptr<drivers::gpio_encoder::LineSource> line_source_;
  std::unique_ptr<drivers::hokuyo::HokuyoDriver> laser_;
  msg::LaserScan laser_scratch_;
  std::unique_ptr<RecordingFeed> replay_feed_;
  drivers::gpio_encoder::PulseMatcher strobe_;
  msg::StereoImage stereo_scratch_;
  msg::Image image_scratch_;
  std::optional<drivers::aravis_camera::StereoConfig> stereo_cfg_;
  std::unique_ptr<drivers::aravis_camera::CameraApi> stereo_api_left_, stereo_api_right_;
  std::optional<drivers::aravis_camera::CameraConfig> aravis_cfg_;
  std::unique_ptr<drivers::aravis_camera::CameraApi> aravis_api_;
  std::optional<drivers::v4l2_camera::CameraConfig> v4l2_cfg_;
  std::unique_ptr<drivers::v4l2_camera::V4l2Device> v4l2_device_;
  bool device_error_ = false;
  std::vector<std::string> notes_;
};

}  // namespace

int cmd_fly(const std::vector<std::string>& args) {
  std::string config_path, out_dir = "./rivermap-fly";
  std::optional<double> duration;
  bool check_only = false;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    auto value = [&](const char* name) -> const std::string* {
      if (i + 1 >= args.size()) {
        std::fprintf(stderr, "rivermap fly: %s needs a value\n", name);
        return nullptr;
      }
      return &args[++i];
    };
    if (a == "--help" || a == "-h") {
      std::fputs(kFlyHelp, stdout);
      return kExitOk;
    } else if (a == "--config") {
      const std::string* v = value("--config");
      if (v == nullptr) return kExitUsage;
      config_path = *v;
    } else if (a == "--out") {
      const std::string* v = value("--out");
      if (v == nullptr) return kExitUsage;
      out_dir = *v;
    } else if (a == "--check") {
      check_only = true;
    } else if (a == "--duration") {
      const std::string* v = value("--duration");
      if (v == nullptr) return kExitUsage;
      char* end = nullptr;
      const double d = std::strtod(v->c_str(), &end);
      if (end == v->c_str() || *end != '\0' || !(d > 0) || d > kMaxDuration_s) {
        std::fprintf(stderr, "rivermap fly: --duration wants seconds in (0, 86400], got '%s'\n", v->c_str());
        return kExitUsage;
      }
      duration = d;
    } else {
      std::fprintf(stderr, "rivermap fly: unknown argument '%s'\n%s", a.c_str(), kFlyHelp);
      return kExitUsage;
    }
  }
  if (config_path.empty()) {
    std::fprintf(stderr, "rivermap fly: --config FILE is required (devices come from it)\n");
    return kExitUsage;
  }
  Result<config::Config> cfg = config::Config::load_file(config_path);
  if (!cfg) return fail("fly", cfg.status());
  Result<FlyConfig> fly = fly_config_from(*cfg);
  if (!fly) return fail("fly", Status(ErrorCode::kConfig, fly.status().message()));
  if (duration) fly->duration_s = *duration;
  Result<dds::DdsOptions> dds_opts = dds::options_from_config(*cfg);
  if (!dds_opts) return fail("fly", dds_opts.status());

  record::McapInput replay;
  TimeNs mission_start_ns = kFlyEpochNs;
  if (!fly->replay.empty()) {
    if (Status st = replay.open(fly->replay); !st) return fail("fly", Status(st.code(), fly->replay + ": " + st.message()));
    mission_start_ns = replay.reader().start_time_ns();
  }
  DriverFeed feed(*cfg, *fly, fly->replay.empty() ? nullptr : &replay);
  if (Status st = feed.open_devices(); !st) return fail("fly", st);

  std::vector<std::unique_ptr<runtime::Module>> graph = modules::make_module_graph();
  if (check_only) {
    // The modules configure as in flight (in the replay scheduler: no DDS, no threads).
    runtime::ReplayScheduler scheduler(*cfg);
    for (auto& m : graph) scheduler.add_module(*m);
    if (Status st = scheduler.configure(); !st) return fail("fly", st);
    if (Status st = cfg->check_unclaimed(); !st) return fail("fly", st);
    scheduler.stop();
    std::printf("config ok: %s\n", config_path.c_str());
    return kExitOk;
  }
  if (Status st = make_dirs(out_dir); !st) return fail("fly", st);
  RunReport r;
  r.mode = "fly";
  Status run_status, output_status;
  if (Status st = run_flight_session(*cfg, graph, *dds_opts, "rivermap_fly", mission_start_ns, out_dir, feed, r,
                                     run_status, output_status);
      !st) {
    return fail("fly", st);
  }
  if (feed.device_error()) {
    std::fprintf(stderr, "rivermap fly: %s\n", run_status.to_string().c_str());
    return kExitDevice;
  }
  for (const std::string& n : feed.notes()) r.notes.push_back(n);
  return finish_run("fly", out_dir, ReportSource{config_path, fly->replay.empty() ? nullptr : &replay.reader().recovery()},
                    r, run_status, output_status);
}

}  // namespace rivermap::cli

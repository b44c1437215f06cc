// A CameraApi that replays scripted buffers and faults, for the driver's
// unit tests (no Aravis, no timing: pop() never sleeps, so tests drive time
// with a SimClock). Thread-safe, so a test thread may queue frames while the
// driver pops. pop() moves the next queued frame out without allocating.
#pragma once

#include <cstdint>
#include <deque>
#include <mutex>
#include <string>
#include <vector>

#include "drivers/aravis_camera/camera_api.hpp"

namespace rivermap::drivers::aravis_camera {

struct ScriptedFrame {
  FrameStatus status = FrameStatus::kOk;
  std::uint32_t width = 0, height = 0, x_padding = 0;
  std::uint32_t pfnc = kPfncMono8;
  std::uint64_t frame_id = 0;
  std::uint64_t device_timestamp_ns = 0;
  std::uint64_t system_timestamp_ns = 0;
  std::vector<std::uint8_t> bytes;  // height * (width * bpp + x_padding)
};

class ScriptedCamera final : public CameraApi {
 public:
  explicit ScriptedCamera(std::string name = "scripted camera");

  Status open(const std::string& device) override;
  void close() override;
  bool is_open() const override;
  Result<std::vector<std::string>> available_pixel_formats() override;
  Status set_pixel_format(const std::string& genicam_name) override;
  Status set_exposure_us(double exposure_us) override;
  Status set_gain_db(double gain_db) override;
  Status set_frame_rate(double fps) override;
  Status set_trigger(TriggerMode mode) override;
  Result<CameraSettings> read_settings() override;
  Status start_stream(std::size_t buffers) override;
  void stop_stream() override;
  bool pop(StreamFrame& out, int timeout_ms) override;
  void release() override;
  StreamStatistics statistics() const override;
  Status software_trigger() override;
  bool device_lost() const override;
  std::uint64_t host_time_ns() const override;
  const std::string& name() const override { return name_; }

  // Script.
  void set_offered_formats(std::vector<std::string> names);
  // Region and the row padding its buffers carry (in the payload size, as
  // PayloadSize includes it on real cameras).
  void set_geometry(std::uint32_t width, std::uint32_t height, std::uint32_t x_padding = 0);
  void queue(ScriptedFrame frame);
  // A Mono8 frame of the current geometry whose pixel (x, y) is (x + y + id) % 251.
  ScriptedFrame make_frame(std::uint64_t id, std::uint64_t device_ns, std::uint64_t system_ns) const;
  void fail_next_opens(int n, Status why);
  void lose_device();  // device_lost() until the next open()
  void set_statistics(const StreamStatistics& s);
  void set_host_time(std::uint64_t ns);
  // What the driver did.
  int opens() const;
  int triggers() const;
  std::size_t stream_buffers() const;
  double exposure_us() const;
  double gain_db() const;
  double frame_rate() const;
  TriggerMode trigger() const;
  std::string pixel_format() const;
  bool streaming() const;

 private:
  mutable std::mutex mu_;
  std::string name_;
  std::vector<std::string> offered_{"Mono8", "BayerRG8", "RGB8", "Mono16"};
  std::string pixel_format_ = "Mono8";
  std::uint32_t width_ = 64, height_ = 48, x_padding_ = 0;
  double exposure_us_ = 0, gain_db_ = 0, fps_ = 0;
  TriggerMode trigger_ = TriggerMode::kFree;
  bool open_ = false, streaming_ = false, lost_ = false;
  std::size_t buffers_ = 0;
  int opens_ = 0, triggers_ = 0, failing_opens_ = 0;
  Status open_failure_;
  std::deque<ScriptedFrame> frames_;
  ScriptedFrame held_;
  bool holding_ = false;
  StreamStatistics stats_;
  std::uint64_t host_ns_ = 0;
};

}  // namespace rivermap::drivers::aravis_camera

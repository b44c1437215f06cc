// CameraApi over the Aravis 0.8 C API (GigE Vision and USB3 Vision). This
// header keeps GLib and Aravis out of its includers; aravis_api.cpp is the
// only file of rivermap that includes <arv.h>.
//
// Opening. open(device) calls arv_camera_new(device). Aravis tries its
// enabled interfaces in order (Fake, USB3Vision, GigEVision): a dotted IPv4
// address is resolved by the GigE interface without discovery (it picks the
// local interface whose subnet holds the address and talks unicast to it:
// "127.0.0.1" only ever sends to 127.0.0.1); any other id makes the GigE
// interface broadcast a discovery packet on every IPv4 interface. Where that
// is not wanted (the tests, a bench on a shared network), disable the GigE
// interface with set_aravis_interfaces() and open cameras by address.
//
// Streaming. start_stream(n) allocates one block of n x payload bytes and
// wraps it in n ArvBuffers (arv_buffer_new with preallocated memory), pushes
// them and starts continuous acquisition. pop() is
// arv_stream_timeout_pop_buffer, release() arv_stream_push_buffer; neither
// allocates in rivermap code. A stream callback (on Aravis' stream thread)
// counts each finished buffer with a release increment that pop() acquires
// (waiting, at most 1000 yields, for the callback that may run just after
// the buffer was queued), so that the buffer bytes written on that thread are
// ordered before the driver reads them in a way ThreadSanitizer can see
// (GLib's queues synchronise through raw futexes, which it cannot); the same
// is done the other way (release before each push, acquire when the stream
// starts filling), which orders the driver's read before the refill. Without
// these TSan reports every packet copy, and its reporting alone (even when
// suppressed) slows the stream thread until every frame times out.
//
// Loss. "control-lost" (the GigE heartbeat could not reach the camera) sets
// device_lost(); close() then skips AcquisitionStop. Tearing down a GigE
// camera that is gone still blocks inside Aravis for about 10 s (the stream
// and device finalizers write registers with 5 x 500 ms retries each; the
// timeouts are not settable in 0.8.26).
//
// Timestamps. device_timestamp_ns is arv_buffer_get_timestamp (the camera's
// clock, GigE tick frequency scaled to ns by Aravis); system_timestamp_ns is
// arv_buffer_get_system_timestamp, g_get_real_time() x 1000 taken by the
// stream thread on reception, which host_time_ns() reads too.
//
// Gain. set_gain_db uses arv_camera_set_gain: "Gain" (dB in SFNC) where the
// camera has it, else "GainRaw" in the camera's own units (the Aravis fake
// camera has only GainRaw, an integer 0..10 that scales its test pattern).
#pragma once

#include <memory>
#include <string>

#include "drivers/aravis_camera/camera_api.hpp"

namespace rivermap::drivers::aravis_camera {

// Which Aravis interfaces arv_camera_new may use (process-wide, as in Aravis).
struct AravisInterfaces {
  bool gige = true;   // "GigEVision"
  bool usb3 = true;   // "USB3Vision"
  bool fake = false;  // "Fake": in-process fake cameras "Fake_1" (each open is an independent camera)
};
void set_aravis_interfaces(const AravisInterfaces& interfaces);
// Releases Aravis' process-wide state (arv_shutdown); call once at exit.
void aravis_shutdown();

class AravisCameraApi final : public CameraApi {
 public:
  AravisCameraApi();
  ~AravisCameraApi() override;
  AravisCameraApi(const AravisCameraApi&) = delete;
  AravisCameraApi& operator=(const AravisCameraApi&) = delete;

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
  const std::string& name() const override;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace rivermap::drivers::aravis_camera

#include "drivers/aravis_camera/aravis_api.hpp"

#include <arv.h>

#include <algorithm>
#include <atomic>
#include <cstring>
#include <thread>

namespace rivermap::drivers::aravis_camera {
namespace {

template <std::size_t N>
void copy_text(std::array<char, N>& dst, const char* src) {
  const std::size_t n = src ? std::min(std::strlen(src), N - 1) : 0;
  if (n) std::memcpy(dst.data(), src, n);
  dst[n] = '\0';
}

// Consumes `e` (may be null) into a Status "<device>: <what>: <message>".
Status take_error(GError*& e, ErrorCode code, const std::string& device, const char* what) {
  std::string text = device + ": " + what + ": " + (e && e->message ? e->message : "unknown Aravis error");
  if (e && e->domain == ARV_DEVICE_ERROR && e->code == ARV_DEVICE_ERROR_TIMEOUT) code = ErrorCode::kTimeout;
  g_clear_error(&e);
  return Status(code, std::move(text));
}

FrameStatus map_status(ArvBufferStatus s) {
  switch (s) {
    case ARV_BUFFER_STATUS_SUCCESS: return FrameStatus::kOk;
    case ARV_BUFFER_STATUS_TIMEOUT: return FrameStatus::kTimeout;
    case ARV_BUFFER_STATUS_MISSING_PACKETS: return FrameStatus::kMissingPackets;
    case ARV_BUFFER_STATUS_WRONG_PACKET_ID: return FrameStatus::kWrongPacketId;
    case ARV_BUFFER_STATUS_SIZE_MISMATCH: return FrameStatus::kSizeMismatch;
    case ARV_BUFFER_STATUS_ABORTED: return FrameStatus::kAborted;
    default: return FrameStatus::kOther;
  }
}

void enable(const char* id, bool on) {
  if (on) {
    arv_enable_interface(id);
  } else {
    arv_disable_interface(id);
  }
}

}  // namespace

void set_aravis_interfaces(const AravisInterfaces& interfaces) {
  enable("GigEVision", interfaces.gige);
  enable("USB3Vision", interfaces.usb3);
  enable("Fake", interfaces.fake);
}

void aravis_shutdown() { arv_shutdown(); }

struct AravisCameraApi::Impl {
  std::string name = "aravis";
  ArvCamera* camera = nullptr;
  ArvStream* stream = nullptr;
  ArvBuffer* held = nullptr;
  gulong lost_handler = 0;
  std::atomic<bool> lost{false};
  // Bumped by the stream thread for each finished buffer (release) and
  // awaited by pop() (acquire): the happens-before edge of the buffer bytes.
  // Aravis 0.8 runs the BUFFER_DONE callback just before or just after it
  // queues the buffer, depending on the stream type, so pop() waits (bounded)
  // until the callbacks have caught up with the buffers it took.
  std::atomic<std::uint64_t> done{0};
  std::uint64_t popped = 0;
  // The other direction: bumped (release) before every buffer is handed to
  // the stream, acquired by the stream thread when it starts filling one, so
  // that the driver's last read of a buffer is ordered before its refill.
  std::atomic<std::uint64_t> given{0};

  void give(ArvBuffer* b) {
    given.fetch_add(1, std::memory_order_release);
    arv_stream_push_buffer(stream, b);
  }
  std::unique_ptr<std::uint8_t[]> memory;
  std::size_t memory_bytes = 0;

  static void on_control_lost(ArvDevice* /*device*/, gpointer self) {
    static_cast<Impl*>(self)->lost.store(true, std::memory_order_release);
  }
  static void on_stream_event(void* self, ArvStreamCallbackType type, ArvBuffer* /*buffer*/) {
    if (type == ARV_STREAM_CALLBACK_TYPE_START_BUFFER) {
      static_cast<void>(static_cast<Impl*>(self)->given.load(std::memory_order_acquire));
    } else if (type == ARV_STREAM_CALLBACK_TYPE_BUFFER_DONE) {
      static_cast<Impl*>(self)->done.fetch_add(1, std::memory_order_release);
    }
  }
};

AravisCameraApi::AravisCameraApi() : impl_(std::make_unique<Impl>()) {}

AravisCameraApi::~AravisCameraApi() { close(); }

const std::string& AravisCameraApi::name() const { return impl_->name; }

bool AravisCameraApi::is_open() const { return impl_->camera != nullptr; }

bool AravisCameraApi::device_lost() const { return impl_->lost.load(std::memory_order_acquire); }

std::uint64_t AravisCameraApi::host_time_ns() const {
  return static_cast<std::uint64_t>(g_get_real_time()) * 1000u;
}

Status AravisCameraApi::open(const std::string& device) {
  close();
  impl_->name = "aravis camera '" + device + "'";
  impl_->lost.store(false, std::memory_order_release);
  GError* e = nullptr;
  ArvCamera* cam = arv_camera_new(device.c_str(), &e);
  if (cam == nullptr) {
    const bool not_found = e && e->domain == ARV_DEVICE_ERROR && e->code == ARV_DEVICE_ERROR_NOT_FOUND;
    return take_error(e, not_found ? ErrorCode::kNotFound : ErrorCode::kUnavailable, impl_->name, "cannot open");
  }
  g_clear_error(&e);
  impl_->camera = cam;
  impl_->lost_handler =
      g_signal_connect(arv_camera_get_device(cam), "control-lost", G_CALLBACK(&Impl::on_control_lost), impl_.get());
  return Status::ok();
}

void AravisCameraApi::close() {
  stop_stream();
  if (impl_->camera) {
    if (impl_->lost_handler) g_signal_handler_disconnect(arv_camera_get_device(impl_->camera), impl_->lost_handler);
    impl_->lost_handler = 0;
    g_clear_object(&impl_->camera);
  }
}

Result<std::vector<std::string>> AravisCameraApi::available_pixel_formats() {
  if (!impl_->camera) return Status(ErrorCode::kUnavailable, impl_->name + ": not open");
  GError* e = nullptr;
  guint n = 0;
  const char** names = arv_camera_dup_available_pixel_formats_as_strings(impl_->camera, &n, &e);
  if (e) {
    g_free(names);
    return take_error(e, ErrorCode::kUnavailable, impl_->name, "PixelFormat entries");
  }
  std::vector<std::string> out;
  out.reserve(n);
  for (guint i = 0; i < n; ++i) {
    if (names[i]) out.emplace_back(names[i]);
  }
  g_free(names);  // the strings belong to the GenICam tree
  return out;
}

Status AravisCameraApi::set_pixel_format(const std::string& genicam_name) {
  if (!impl_->camera) return Status(ErrorCode::kUnavailable, impl_->name + ": not open");
  GError* e = nullptr;
  arv_camera_set_pixel_format_from_string(impl_->camera, genicam_name.c_str(), &e);
  if (e) return take_error(e, ErrorCode::kUnsupported, impl_->name, ("PixelFormat " + genicam_name).c_str());
  return Status::ok();
}

Status AravisCameraApi::set_exposure_us(double exposure_us) {
  if (!impl_->camera) return Status(ErrorCode::kUnavailable, impl_->name + ": not open");
  GError* e = nullptr;
  if (!arv_camera_is_exposure_time_available(impl_->camera, &e)) {
    if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "exposure time");
    return Status(ErrorCode::kUnsupported, impl_->name + ": the camera has no exposure time control");
  }
  if (arv_camera_is_exposure_auto_available(impl_->camera, &e)) {
    arv_camera_set_exposure_time_auto(impl_->camera, ARV_AUTO_OFF, &e);
  }
  if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "ExposureAuto Off");
  arv_camera_set_exposure_time(impl_->camera, exposure_us, &e);
  if (e) return take_error(e, ErrorCode::kInvalidArgument, impl_->name, "exposure time");
  return Status::ok();
}

Status AravisCameraApi::set_gain_db(double gain_db) {
  if (!impl_->camera) return Status(ErrorCode::kUnavailable, impl_->name + ": not open");
  GError* e = nullptr;
  if (!arv_camera_is_gain_available(impl_->camera, &e)) {
    if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "gain");
    return Status(ErrorCode::kUnsupported, impl_->name + ": the camera has no gain control");
  }
  if (arv_camera_is_gain_auto_available(impl_->camera, &e)) arv_camera_set_gain_auto(impl_->camera, ARV_AUTO_OFF, &e);
  if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "GainAuto Off");
  arv_camera_set_gain(impl_->camera, gain_db, &e);
  if (e) return take_error(e, ErrorCode::kInvalidArgument, impl_->name, "gain");
  return Status::ok();
}

Status AravisCameraApi::set_frame_rate(double fps) {
  if (!impl_->camera) return Status(ErrorCode::kUnavailable, impl_->name + ": not open");
  GError* e = nullptr;
  if (!arv_camera_is_frame_rate_available(impl_->camera, &e)) {
    if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "frame rate");
    return Status(ErrorCode::kUnsupported, impl_->name + ": the camera has no frame rate control");
  }
  arv_camera_set_frame_rate(impl_->camera, fps, &e);
  if (e) return take_error(e, ErrorCode::kInvalidArgument, impl_->name, "frame rate");
  return Status::ok();
}

Status AravisCameraApi::set_trigger(TriggerMode mode) {
  if (!impl_->camera) return Status(ErrorCode::kUnavailable, impl_->name + ": not open");
  GError* e = nullptr;
  if (mode == TriggerMode::kFree) {
    // A camera without any trigger feature is free running already.
    if (arv_camera_is_feature_available(impl_->camera, "TriggerMode", nullptr)) arv_camera_clear_triggers(impl_->camera, &e);
    if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "clear triggers");
    return Status::ok();
  }
  const char* source = mode == TriggerMode::kSoftware ? "Software" : "Line0";
  guint n = 0;
  const char** sources = arv_camera_dup_available_trigger_sources(impl_->camera, &n, &e);
  if (e) {
    g_free(sources);
    return take_error(e, ErrorCode::kUnsupported, impl_->name, "TriggerSource entries");
  }
  bool offered = false;
  std::string list;
  for (guint i = 0; i < n; ++i) {
    if (!sources[i]) continue;
    offered = offered || std::strcmp(sources[i], source) == 0;
    if (!list.empty()) list += ", ";
    list += sources[i];
  }
  g_free(sources);
  if (!offered) {
    return Status(ErrorCode::kUnsupported, impl_->name + ": trigger source " + source +
                                               " not offered; the camera offers: " + (list.empty() ? "none" : list));
  }
  arv_camera_set_trigger(impl_->camera, source, &e);
  if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, ("trigger " + std::string(source)).c_str());
  return Status::ok();
}

Result<CameraSettings> AravisCameraApi::read_settings() {
  ArvCamera* cam = impl_->camera;
  if (!cam) return Status(ErrorCode::kUnavailable, impl_->name + ": not open");
  CameraSettings s;
  GError* e = nullptr;
  // Identification strings are optional features: a missing one stays "".
  copy_text(s.vendor, arv_camera_get_vendor_name(cam, &e));
  g_clear_error(&e);
  copy_text(s.model, arv_camera_get_model_name(cam, &e));
  g_clear_error(&e);
  copy_text(s.serial, arv_camera_get_device_serial_number(cam, &e));
  g_clear_error(&e);
  copy_text(s.device_id, arv_camera_get_device_id(cam, &e));
  g_clear_error(&e);

  s.pfnc = static_cast<std::uint32_t>(arv_camera_get_pixel_format(cam, &e));
  if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "PixelFormat");
  copy_text(s.pixel_format, arv_camera_get_pixel_format_as_string(cam, &e));
  if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "PixelFormat");
  gint x = 0, y = 0, w = 0, h = 0;
  arv_camera_get_region(cam, &x, &y, &w, &h, &e);
  if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "region");
  s.width = static_cast<std::uint32_t>(std::max(w, 0));
  s.height = static_cast<std::uint32_t>(std::max(h, 0));
  s.payload_bytes = arv_camera_get_payload(cam, &e);
  if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "PayloadSize");
  if (arv_camera_is_exposure_time_available(cam, nullptr)) {
    s.exposure_us = arv_camera_get_exposure_time(cam, &e);
    if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "exposure time");
  }
  if (arv_camera_is_gain_available(cam, nullptr)) {
    s.gain = arv_camera_get_gain(cam, &e);
    if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "gain");
  }
  if (arv_camera_is_frame_rate_available(cam, nullptr)) {
    s.frame_rate_hz = arv_camera_get_frame_rate(cam, &e);
    if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "frame rate");
  }
  if (arv_camera_is_feature_available(cam, "TriggerMode", nullptr)) {
    const char* tm = arv_camera_get_string(cam, "TriggerMode", &e);
    s.trigger_on = tm && std::strcmp(tm, "On") == 0;
    g_clear_error(&e);
    if (s.trigger_on) {
      copy_text(s.trigger_source, arv_camera_get_trigger_source(cam, &e));
      g_clear_error(&e);
    }
  }
  return s;
}

Status AravisCameraApi::start_stream(std::size_t buffers) {
  if (!impl_->camera) return Status(ErrorCode::kUnavailable, impl_->name + ": not open");
  stop_stream();
  GError* e = nullptr;
  const std::size_t payload = arv_camera_get_payload(impl_->camera, &e);
  if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "PayloadSize");
  if (payload == 0 || buffers == 0) return Status(ErrorCode::kInvalidArgument, impl_->name + ": zero payload or buffers");
  // The pixel memory exists before the stream thread does.
  const std::size_t bytes = payload * buffers;
  if (bytes > impl_->memory_bytes) {
    impl_->memory = std::make_unique<std::uint8_t[]>(bytes);
    impl_->memory_bytes = bytes;
  }
  impl_->done.store(0, std::memory_order_relaxed);
  impl_->popped = 0;
  ArvStream* stream = arv_camera_create_stream(impl_->camera, &Impl::on_stream_event, impl_.get(), &e);
  if (stream == nullptr) return take_error(e, ErrorCode::kUnavailable, impl_->name, "create stream");
  g_clear_error(&e);
  impl_->stream = stream;
  for (std::size_t i = 0; i < buffers; ++i) impl_->give(arv_buffer_new(payload, impl_->memory.get() + i * payload));
  arv_camera_set_acquisition_mode(impl_->camera, ARV_ACQUISITION_MODE_CONTINUOUS, &e);
  if (e) {
    Status st = take_error(e, ErrorCode::kUnavailable, impl_->name, "AcquisitionMode Continuous");
    stop_stream();
    return st;
  }
  arv_camera_start_acquisition(impl_->camera, &e);
  if (e) {
    Status st = take_error(e, ErrorCode::kUnavailable, impl_->name, "AcquisitionStart");
    stop_stream();
    return st;
  }
  return Status::ok();
}

void AravisCameraApi::stop_stream() {
  if (!impl_->stream) return;
  if (impl_->held) {
    impl_->give(impl_->held);
    impl_->held = nullptr;
  }
  if (impl_->camera && !device_lost()) {
    GError* e = nullptr;
    arv_camera_stop_acquisition(impl_->camera, &e);  // best effort: the camera may be gone
    g_clear_error(&e);
  }
  // Joins the stream thread and unrefs every queued buffer; the pixel memory
  // is ours (preallocated) and outlives them.
  g_clear_object(&impl_->stream);
}

bool AravisCameraApi::pop(StreamFrame& out, int timeout_ms) {
  if (!impl_->stream) return false;
  if (impl_->held) release();
  const guint64 timeout_us = static_cast<guint64>(std::max(timeout_ms, 0)) * 1000u;
  ArvBuffer* b = timeout_us ? arv_stream_timeout_pop_buffer(impl_->stream, timeout_us) : arv_stream_try_pop_buffer(impl_->stream);
  if (b == nullptr) return false;
  const std::uint64_t want = ++impl_->popped;
  for (int i = 0; i < 1000 && impl_->done.load(std::memory_order_acquire) < want; ++i) std::this_thread::yield();
  impl_->held = b;
  out = StreamFrame{};
  out.status = map_status(arv_buffer_get_status(b));
  out.frame_id = arv_buffer_get_frame_id(b);
  out.device_timestamp_ns = arv_buffer_get_timestamp(b);
  out.system_timestamp_ns = arv_buffer_get_system_timestamp(b);
  if (out.status != FrameStatus::kOk) return true;
  const ArvBufferPayloadType type = arv_buffer_get_payload_type(b);
  if (type != ARV_BUFFER_PAYLOAD_TYPE_IMAGE && type != ARV_BUFFER_PAYLOAD_TYPE_EXTENDED_CHUNK_DATA) {
    out.status = FrameStatus::kNotImage;
    return true;
  }
  std::size_t size = 0;
  out.data = static_cast<const std::uint8_t*>(arv_buffer_get_image_data(b, &size));
  out.size = size;
  out.width = static_cast<std::uint32_t>(std::max(arv_buffer_get_image_width(b), 0));
  out.height = static_cast<std::uint32_t>(std::max(arv_buffer_get_image_height(b), 0));
  gint xp = 0, yp = 0;
  arv_buffer_get_image_padding(b, &xp, &yp);
  out.x_padding = static_cast<std::uint32_t>(std::max(xp, 0));
  out.pfnc = static_cast<std::uint32_t>(arv_buffer_get_image_pixel_format(b));
  return true;
}

void AravisCameraApi::release() {
  if (impl_->held && impl_->stream) impl_->give(impl_->held);
  impl_->held = nullptr;
}

StreamStatistics AravisCameraApi::statistics() const {
  StreamStatistics s;
  if (!impl_->stream) return s;
  guint64 c = 0, f = 0, u = 0;
  arv_stream_get_statistics(impl_->stream, &c, &f, &u);
  s.completed = c;
  s.failed = f;
  s.underrun = u;
  return s;
}

Status AravisCameraApi::software_trigger() {
  if (!impl_->camera) return Status(ErrorCode::kUnavailable, impl_->name + ": not open");
  GError* e = nullptr;
  arv_camera_software_trigger(impl_->camera, &e);
  if (e) return take_error(e, ErrorCode::kUnavailable, impl_->name, "TriggerSoftware");
  return Status::ok();
}

}  // namespace rivermap::drivers::aravis_camera

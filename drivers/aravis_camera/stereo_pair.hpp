// Two Aravis cameras on one trigger -> msg::StereoImage.
//
// The left and right AravisCameraDriver run on the pair's thread (poll_once
// polls both); each complete image is copied into a fixed set of pending
// slots (kDepth per side, sized at connect) and matched with the other
// side's pending image whose mid-exposure stamp is closest, if within the
// tolerance (default: half the frame period). A pair carries both planes,
// timestamp_sample = the mean of the two stamps (hardware-triggered cameras
// agree to the stamping error), timestamp = when it was matched, frame_seq =
// pairs since start. An image that can no longer be matched (the other side
// is already past it by more than the tolerance, or its side's slots are
// full) is dropped and counted as unmatched for its side. Software trigger
// mode triggers both cameras back to back.
//
// Memory: connect() sizes the slots and the pair to the cameras' images;
// matching and publishing allocate nothing.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <mutex>

#include "drivers/aravis_camera/aravis_camera.hpp"
#include "image.h"

namespace rivermap::drivers::aravis_camera {

struct StereoConfig {
  CameraConfig left;   // camera_frame forced to FRAME_CAMERA_LEFT
  CameraConfig right;  // camera_frame forced to FRAME_CAMERA_RIGHT
  TimeNs match_tolerance_ns = 0;  // 0 = half of 1/fps
};

// The config section "aravis_stereo"; the cameras' other settings come from
// "aravis_camera" (the same for both).
inline constexpr std::array<config::ParamSpec, 3> kStereoParams{{
    {.key = "left_device", .type = config::ParamType::kString, .unit = "", .default_value = "",
     .description = "Left camera: IPv4 address or Aravis device id (required)"},
    {.key = "right_device", .type = config::ParamType::kString, .unit = "", .default_value = "",
     .description = "Right camera: IPv4 address or Aravis device id (required)"},
    {.key = "match_tolerance_us", .type = config::ParamType::kDouble, .unit = "us", .default_value = "0", .min = 0,
     .max = 1e6, .description = "Largest stamp difference of a pair; 0 = half the frame period"},
}};

// Pure matching logic (no cameras): tests drive it directly.
class StereoMatcher {
 public:
  static constexpr std::size_t kDepth = 4;

  explicit StereoMatcher(TimeNs tolerance_ns = 0) : tolerance_ns_(tolerance_ns) {}
  void set_tolerance(TimeNs tolerance_ns) { tolerance_ns_ = tolerance_ns; }
  TimeNs tolerance() const { return tolerance_ns_; }
  // Sizes every slot and the pair for planes of up to `bytes` (allocates).
  void reserve(std::size_t bytes);
  // Drops everything pending (counted as unmatched).
  void clear();
  // Takes one image of a side; true when it completed a pair, which pair()
  // then holds until the next push.
  bool push(bool right, const msg::Image& image, TimeNs now_ns);
  const msg::StereoImage& pair() const { return pair_; }

  std::uint64_t pairs() const { return pairs_; }
  std::uint64_t unmatched_left() const { return unmatched_[0]; }
  std::uint64_t unmatched_right() const { return unmatched_[1]; }

 private:
  struct Slot {
    bool used = false;
    TimeNs t_ns = 0;
    msg::ImagePlane plane;
  };
  struct Side {
    std::array<Slot, kDepth> slots;
  };
  void drop(std::size_t side, Slot& s);

  TimeNs tolerance_ns_;
  std::array<Side, 2> sides_;
  msg::StereoImage pair_;
  std::uint64_t pairs_ = 0;
  std::array<std::uint64_t, 2> unmatched_{};
};

struct StereoHealth {
  CameraHealth left, right;
  std::uint64_t pairs = 0;
  std::uint64_t unmatched_left = 0;
  std::uint64_t unmatched_right = 0;
};

class StereoPair {
 public:
  using PairCallback = std::function<void(const msg::StereoImage&)>;

  // The apis and clock must outlive the pair.
  StereoPair(const StereoConfig& config, CameraApi& left, CameraApi& right, const Clock& clock, PairCallback on_pair);
  StereoPair(const StereoPair&) = delete;
  StereoPair& operator=(const StereoPair&) = delete;

  // Reads sections "aravis_camera" and "aravis_stereo".
  static Result<StereoConfig> config_from(const config::Config& cfg);

  Status connect();  // both cameras (one attempt each)
  // One poll of each camera (left waits up to timeout_ms, right does not wait
  // when left delivered). Returns false when stop was requested.
  bool poll_once(int timeout_ms);
  void run();
  void request_stop();
  void stop();
  Status software_trigger();  // both, back to back

  StereoHealth health() const;
  AravisCameraDriver& left() { return left_; }
  AravisCameraDriver& right() { return right_; }

 private:
  void on_image(bool right, const msg::Image& image);
  void prepare();  // sizes the matcher after a connect

  const Clock& clock_;
  PairCallback on_pair_;
  AravisCameraDriver left_;
  AravisCameraDriver right_;
  mutable std::mutex mu_;  // matcher counters vs health()
  StereoMatcher matcher_;
  std::size_t reserved_bytes_ = 0;
  std::uint64_t left_images_ = 0;  // the pair's thread only
};

}  // namespace rivermap::drivers::aravis_camera

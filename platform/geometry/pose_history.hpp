// A fixed ring of the latest N body poses (world ENU <- body) in increasing
// time, and the pose at an image's capture time: what the camera modules
// (river_segmentation, river_map) keep of rt/gt/pose or rt/estimation/pose.
// No allocation: the ring is a member array.
#pragma once

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <cstddef>

#include "platform/clock/clock.hpp"

namespace rivermap::geometry {

struct TimedPose {
  TimeNs t_ns = 0;
  Eigen::Quaterniond q = Eigen::Quaterniond::Identity();  // world <- body
  Eigen::Vector3d p_m = Eigen::Vector3d::Zero();          // body origin in the world [m]
};

template <std::size_t N>
class PoseHistory {
  static_assert(N >= 2, "interpolation needs two poses");

 public:
  bool empty() const { return count_ == 0; }
  std::size_t size() const { return count_; }
  const TimedPose& newest() const { return get(count_ - 1); }  // !empty()
  void clear() { count_ = 0; }

  // Stores p unless it is not newer than the newest pose (false); full: the
  // oldest is overwritten.
  bool push(const TimedPose& p) {
    if (count_ > 0 && p.t_ns <= newest().t_ns) return false;
    ring_[head_] = p;
    head_ = (head_ + 1) % N;
    count_ = std::min(count_ + 1, N);
    return true;
  }

  // The pose at t: between two poses around t (at most 2 max_gap_ns apart),
  // linear in position and slerp in attitude; the newest (oldest) pose as it
  // is when t is at most max_gap_ns after (before) it. Else false.
  bool at(TimeNs t, TimeNs max_gap_ns, TimedPose& out) const {
    if (count_ == 0) return false;
    const TimedPose& oldest = get(0);
    const TimedPose& last = newest();
    if (t >= last.t_ns) {
      out = last;
      return t - last.t_ns <= max_gap_ns;
    }
    if (t <= oldest.t_ns) {
      out = oldest;
      return oldest.t_ns - t <= max_gap_ns;
    }
    for (std::size_t i = count_ - 1; i > 0; --i) {
      const TimedPose& a = get(i - 1);
      const TimedPose& b = get(i);
      if (a.t_ns <= t && t <= b.t_ns) {
        const double f = static_cast<double>(t - a.t_ns) / static_cast<double>(std::max<TimeNs>(b.t_ns - a.t_ns, 1));
        out = TimedPose{t, a.q.slerp(f, b.q), a.p_m + f * (b.p_m - a.p_m)};
        return b.t_ns - a.t_ns <= 2 * max_gap_ns;
      }
    }
    return false;
  }

 private:
  const TimedPose& get(std::size_t i) const { return ring_[(head_ + N - count_ + i) % N]; }  // 0 = oldest
  std::array<TimedPose, N> ring_{};
  std::size_t head_ = 0, count_ = 0;  // head_: the next slot
};

}  // namespace rivermap::geometry

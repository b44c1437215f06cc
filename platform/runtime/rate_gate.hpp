// Decimates a stream to a period on its own timestamps: the camera modules
// take 2 Hz of a 5 Hz camera. The phase is kept (2 Hz from 5 Hz frames
// alternates 2 and 3 frames apart); after a gap longer than a period it
// restarts at the next sample.
#pragma once

#include "platform/clock/clock.hpp"

namespace rivermap::runtime {

class RateGate {
 public:
  void set_period(TimeNs period_ns) { period_ns_ = period_ns; }
  // true: take the sample at t.
  bool take(TimeNs t) {
    if (started_ && t < next_due_ns_) return false;
    next_due_ns_ = started_ && t - next_due_ns_ < period_ns_ ? next_due_ns_ + period_ns_ : t + period_ns_;
    started_ = true;
    return true;
  }

 private:
  TimeNs period_ns_ = 0, next_due_ns_ = 0;
  bool started_ = false;
};

}  // namespace rivermap::runtime

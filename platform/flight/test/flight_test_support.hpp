// Shared by the flight runtime's test programs: a bounded wait, a relay
// module, and the one DDS participant of a test process.
#pragma once

#include <gtest/gtest.h>
#include <pthread.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <memory>
#include <string_view>
#include <thread>

#include "platform/flight/flight_runtime.hpp"

namespace rivermap::flight::support {

constexpr auto kWaitLimit = std::chrono::seconds(10);
constexpr auto kPoll = std::chrono::milliseconds(10);

template <typename F>
inline bool wait_for(F&& done) {
  const auto end = std::chrono::steady_clock::now() + kWaitLimit;
  while (std::chrono::steady_clock::now() < end) {
    if (done()) return true;
    std::this_thread::sleep_for(kPoll);
  }
  return done();
}

// On the safety thread (or another, for a control): turns each IMU sample
// into a VelocityLimits stamped with the sample's capture time, and records
// the thread it ran on.
class Relay final : public runtime::Module {
 public:
  explicit Relay(runtime::ThreadClass thread = runtime::ThreadClass::kSafety) : thread_(thread) {}
  runtime::ModuleSpec spec() const override { return {"relay", thread_, 256 * 1024}; }
  Status configure(runtime::ModuleContext& ctx) override {
    Result<runtime::Publisher<msg::VelocityLimits>> pub = ctx.advertise(msgs::topics::velocity_limits);
    if (!pub) return pub.status();
    pub_ = *pub;
    return ctx.subscribe(msgs::topics::imu, 8, [this](const msg::Imu& m) {
      out_.timestamp_sample(m.timestamp_sample());
      out_.max_speed_up_m_s(static_cast<float>(m.angular_velocity_rad_s()[0]));
      char name[32] = {};
      pthread_getname_np(pthread_self(), name, sizeof(name));
      thread_ok.store(std::string_view(name) == "rm_safety");
      Status st = pub_.publish(out_);
      if (st) relayed.fetch_add(1);
    });
  }
  std::atomic<int> relayed{0};
  std::atomic<bool> thread_ok{false};

 private:
  runtime::ThreadClass thread_;
  runtime::Publisher<msg::VelocityLimits> pub_;
  msg::VelocityLimits out_;
};

inline dds::Participant& shared_participant() {
  // One participant per test process (Fast DDS does not reuse participant ids).
  static std::unique_ptr<dds::Participant> p = [] {
    dds::DdsOptions o;
    o.domain_id = static_cast<std::uint32_t>(getpid() % 200 + 10);
    o.participant_name = "flight_test";
    Result<std::unique_ptr<dds::Participant>> r = dds::Participant::create(o);
    EXPECT_TRUE(r.is_ok()) << r.status().to_string();
    return r.is_ok() ? std::move(*r) : nullptr;
  }();
  return *p;
}

}  // namespace rivermap::flight::support

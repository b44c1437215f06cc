#include "platform/runtime/replay_scheduler.hpp"

#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "platform/core/sha256.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::runtime {
namespace {

constexpr TimeNs kMs = kNsPerMs;

// Relays each IMU sample's gyro x into a VelocityLimits and logs what it saw.
class Relay final : public Module {
 public:
  ModuleSpec spec() const override { return {"relay", ThreadClass::kSafety, 256 * 1024}; }
  Status configure(ModuleContext& ctx) override {
    ctx_ = &ctx;
    Result<Publisher<msg::VelocityLimits>> pub = ctx.advertise(msgs::topics::velocity_limits);
    if (!pub) return pub.status();
    pub_ = *pub;
    log.reserve(1024);
    return ctx.subscribe(msgs::topics::imu, 4, [this](const msg::Imu& m) {
      log.push_back(ctx_->clock().now_ns());
      out_.timestamp_sample(m.timestamp_sample());
      out_.max_speed_up_m_s(static_cast<float>(m.angular_velocity_rad_s()[0]));
      if (allocate_in_step) leak_.push_back(std::string(64, 'x'));
      Status st = pub_.publish(out_);
      if (!st) ctx_->report_fault(Severity::kError, 1, "publish");
    });
  }
  std::vector<TimeNs> log;
  bool allocate_in_step = false;

 private:
  ModuleContext* ctx_ = nullptr;
  Publisher<msg::VelocityLimits> pub_;
  msg::VelocityLimits out_;
  std::vector<std::string> leak_;
};

// Consumes the relay's output and ticks a timer.
class Sink final : public Module {
 public:
  ModuleSpec spec() const override { return {"sink", ThreadClass::kMapping, 256 * 1024}; }
  Status configure(ModuleContext& ctx) override {
    Status st = ctx.subscribe(msgs::topics::velocity_limits, 4, [this, &ctx](const msg::VelocityLimits& m) {
      seen.push_back({ctx.clock().now_ns(), m.timestamp(), m.max_speed_up_m_s()});
    });
    if (!st) return st;
    seen.reserve(1024);
    ticks.reserve(1024);
    return ctx.add_timer(100 * kMs, [this](TimeNs now) { ticks.push_back(now); });
  }
  struct Seen {
    TimeNs at, stamp;
    float value;
  };
  std::vector<Seen> seen;
  std::vector<TimeNs> ticks;
};

class Greedy final : public Module {
 public:
  ModuleSpec spec() const override { return {"greedy", ThreadClass::kMapping, 1024}; }
  Status configure(ModuleContext&) override {
    buffer_.resize(4096);
    return Status::ok();
  }

 private:
  std::vector<std::byte> buffer_;
};

class DigestSink final : public OutputSink {
 public:
  void on_output(const msgs::TopicInfo& t, const void*, std::span<const std::byte> cdr) override {
    sha.update(t.name.data(), t.name.size());
    sha.update(cdr);
    ++count;
  }
  Sha256 sha;
  int count = 0;
};

msg::Imu imu_sample(TimeNs t, double gx) {
  msg::Imu m;
  m.timestamp_sample(t);
  m.angular_velocity_rad_s({gx, 0, 0});
  return m;
}

TEST(ReplayScheduler, DeliversInTimestampOrderAndStampsPublishTime) {
  config::Config cfg = config::Config::empty();
  ReplayScheduler s(cfg);
  Relay relay;
  Sink sink;
  s.add_module(relay);
  s.add_module(sink);
  ASSERT_TRUE(s.configure().is_ok());
  for (int i = 1; i <= 5; ++i) {
    msg::Imu m = imu_sample(i * 10 * kMs, i);
    ASSERT_TRUE(s.inject(msgs::TopicId::imu, &m, i * 10 * kMs + kMs).is_ok());
  }
  s.run_until(400 * kMs);
  ASSERT_EQ(relay.log.size(), 5u);
  ASSERT_EQ(sink.seen.size(), 5u);
  for (int i = 0; i < 5; ++i) {
    const TimeNs t = static_cast<TimeNs>((i + 1) * 10) * kMs + kMs;
    EXPECT_EQ(relay.log[i], t);           // delivered at its log time
    EXPECT_EQ(sink.seen[i].at, t);        // the relay's output, at the same instant
    EXPECT_EQ(sink.seen[i].stamp, t);     // `timestamp` set by the bus on publish
    EXPECT_FLOAT_EQ(sink.seen[i].value, static_cast<float>(i + 1));
  }
  // Timers: every 100 ms from the first input (11 ms).
  ASSERT_GE(sink.ticks.size(), 3u);
  EXPECT_EQ(sink.ticks[0], 111 * kMs);
  EXPECT_EQ(sink.ticks[1], 211 * kMs);
  EXPECT_EQ(sink.ticks[2], 311 * kMs);
}

TEST(ReplayScheduler, AllocationCounterCatchesAnAllocatingStepAndPassesACleanOne) {
  config::Config cfg = config::Config::empty();
  ReplayScheduler s(cfg);
  Relay relay;
  Sink sink;
  s.add_module(relay);
  s.add_module(sink);
  DigestSink digest;
  s.add_sink(digest);
  ASSERT_TRUE(s.configure().is_ok());
  msg::Imu m = imu_sample(kMs, 0.5);
  ASSERT_TRUE(s.inject(msgs::TopicId::imu, &m, kMs).is_ok());
  {
    test::AllocationScope clean;
    for (int i = 2; i < 300; ++i) {
      m.timestamp_sample(i * kMs);
      ASSERT_TRUE(s.inject(msgs::TopicId::imu, &m, i * kMs).is_ok());
    }
    s.run_until(2000 * kMs);  // timers and runtime health included
    EXPECT_EQ(clean.allocations(), 0u) << "dispatch, publish, serialization and timers must not allocate";
  }
  relay.allocate_in_step = true;
  test::AllocationScope dirty;
  m.timestamp_sample(2001 * kMs);
  ASSERT_TRUE(s.inject(msgs::TopicId::imu, &m, 2001 * kMs).is_ok());
  EXPECT_GE(dirty.allocations(), 1u);
}

TEST(ReplayScheduler, ModuleOverItsMemoryBudgetRefusesToStart) {
  config::Config cfg = config::Config::empty();
  ReplayScheduler s(cfg);
  Greedy greedy;
  s.add_module(greedy);
  const Status st = s.configure();
  ASSERT_FALSE(st.is_ok());
  EXPECT_EQ(st.code(), ErrorCode::kCapacity);
  EXPECT_NE(st.message().find("greedy: configure allocated 4096 bytes, over its budget of 1024 bytes"),
            std::string::npos)
      << st.message();
}

// Publishes `burst` messages in one step.
class Burst final : public Module {
 public:
  ModuleSpec spec() const override { return {"burst", ThreadClass::kSafety, 256 * 1024}; }
  Status configure(ModuleContext& ctx) override {
    Result<Publisher<msg::VelocityLimits>> pub = ctx.advertise(msgs::topics::velocity_limits);
    if (!pub) return pub.status();
    pub_ = *pub;
    return ctx.subscribe(msgs::topics::imu, 1, [this](const msg::Imu&) {
      for (int i = 0; i < 10; ++i) {
        Status st = pub_.publish(out_);
        EXPECT_TRUE(st.is_ok());
      }
    });
  }

 private:
  Publisher<msg::VelocityLimits> pub_;
  msg::VelocityLimits out_;
};

TEST(ReplayScheduler, FullRingDropsAndCountsInHealth) {
  config::Config cfg = config::Config::empty();
  ReplayScheduler s(cfg);
  Burst burst;
  Sink sink;  // velocity_limits depth 4
  s.add_module(burst);
  s.add_module(sink);
  ASSERT_TRUE(s.configure().is_ok());
  EXPECT_EQ(s.health(1).state, msg::MODULE_STATE_RUNNING);
  EXPECT_EQ(s.health(1).memory_budget_bytes, 256u * 1024u);
  EXPECT_GT(s.health(1).memory_used_bytes, 0u);
  msg::Imu m = imu_sample(kMs, 0.0);
  ASSERT_TRUE(s.inject(msgs::TopicId::imu, &m, kMs).is_ok());
  EXPECT_EQ(sink.seen.size(), 4u);
  EXPECT_EQ(s.health(1).dropped_messages, 6u);
  EXPECT_EQ(s.stats().dropped, 6u);
}

std::string run_digest(double perturb) {
  config::Config cfg = config::Config::empty();
  ReplayScheduler s(cfg);
  Relay relay;
  Sink sink;
  DigestSink digest;
  s.add_module(relay);
  s.add_module(sink);
  s.add_sink(digest);
  EXPECT_TRUE(s.configure().is_ok());
  for (int i = 1; i <= 500; ++i) {
    msg::Imu m = imu_sample(i * 10 * kMs, i * 0.01 + (i == 250 ? perturb : 0.0));
    EXPECT_TRUE(s.inject(msgs::TopicId::imu, &m, i * 10 * kMs).is_ok());
  }
  s.run_until(6000 * kMs);
  EXPECT_GT(digest.count, 500);
  return Sha256::hex(digest.sha.finish());
}

TEST(ReplayScheduler, ReplayIsBitIdenticalAndTheDigestSeesOneChangedValue) {
  const std::string a = run_digest(0.0);
  const std::string b = run_digest(0.0);
  const std::string c = run_digest(1e-6);
  EXPECT_EQ(a, b);
  EXPECT_NE(a, c);
}

// Recorded IMU samples as an InputSource, serialized like a recording.
class VectorInput final : public InputSource {
 public:
  explicit VectorInput(const std::vector<TimeNs>& times) {
    const msgs::TopicCodec& codec = *msgs::topic_info(msgs::TopicId::imu).codec;
    for (TimeNs t : times) {
      msg::Imu m = imu_sample(t, 1.0);
      m.timestamp(t);
      std::vector<std::byte> buf(codec.max_serialized_size());
      Result<std::size_t> n = codec.serialize(&m, buf);
      EXPECT_TRUE(n.is_ok());
      buf.resize(*n);
      items_.push_back({t, std::move(buf)});
    }
  }
  bool next(Item& out) override {
    if (next_ == items_.size()) return false;
    out = Item{msgs::TopicId::imu, items_[next_].first, items_[next_].second};
    ++next_;
    return true;
  }
  void corrupt(std::size_t i) { items_[i].second.resize(3); }

 private:
  std::vector<std::pair<TimeNs, std::vector<std::byte>>> items_;
  std::size_t next_ = 0;
};

TEST(ReplayScheduler, RunEndsWithTheDataAndFiresNoTimerAfterTheLastInput) {
  config::Config cfg = config::Config::empty();
  ReplayScheduler s(cfg);
  Relay relay;
  Sink sink;  // 100 ms timer
  s.add_module(relay);
  s.add_module(sink);
  ASSERT_TRUE(s.configure().is_ok());
  VectorInput input({10 * kMs, 20 * kMs, 150 * kMs, 260 * kMs});
  ASSERT_TRUE(s.run(input).is_ok());
  EXPECT_EQ(relay.log.size(), 4u);
  EXPECT_EQ(sink.seen.size(), 4u);
  ASSERT_EQ(sink.ticks.size(), 2u);  // 110 and 210 ms; the 310 ms tick lies after the data
  EXPECT_EQ(sink.ticks[0], 110 * kMs);
  EXPECT_EQ(sink.ticks[1], 210 * kMs);
  EXPECT_EQ(s.stats().inputs_delivered, 4u);
  EXPECT_EQ(s.stats().last_time_ns, 260 * kMs);
}

TEST(ReplayScheduler, CorruptRecordedMessageIsCountedAndReplayGoesOn) {
  config::Config cfg = config::Config::empty();
  ReplayScheduler s(cfg);
  Relay relay;
  s.add_module(relay);
  ASSERT_TRUE(s.configure().is_ok());
  VectorInput input({10 * kMs, 20 * kMs, 30 * kMs});
  input.corrupt(1);
  const Status st = s.run(input);
  EXPECT_EQ(st.code(), ErrorCode::kCorrupt);
  EXPECT_NE(st.message().find("1 recorded messages could not be decoded"), std::string::npos) << st.message();
  EXPECT_NE(st.message().find("rt/sensors/imu"), std::string::npos) << st.message();
  EXPECT_EQ(s.stats().inputs_corrupt, 1u);
  EXPECT_EQ(relay.log.size(), 2u);
}

TEST(Sha256, KnownVectors) {
  Sha256 empty;
  EXPECT_EQ(Sha256::hex(empty.finish()), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  Sha256 abc;
  abc.update("abc", 3);
  EXPECT_EQ(Sha256::hex(abc.finish()), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  Sha256 two_blocks;
  const std::string s = "abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq";
  two_blocks.update(s.data(), s.size());
  EXPECT_EQ(Sha256::hex(two_blocks.finish()), "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
}

}  // namespace
}  // namespace rivermap::runtime

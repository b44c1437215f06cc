#include "platform/runtime/replay_scheduler.hpp"

#include <algorithm>
#include <cstdio>
#include <limits>
#include <string>

#include <time.h>

#include "platform/runtime/configure_module.hpp"
#include "platform/runtime/insn_marker.hpp"
#include "platform/runtime/thread_cpu.hpp"

namespace rivermap::runtime {

namespace {
constexpr TimeNs kNever = std::numeric_limits<TimeNs>::max();

// Step CPU time (thread_cpu.hpp) goes to summary.json only: the replay's
// outputs and health messages never see it.
}  // namespace

struct ReplayScheduler::Impl {
  struct ModuleSlot;

  struct Subscription {
    ModuleSlot* owner = nullptr;
    std::uint32_t index = 0;  // position in subscriptions
    msgs::TopicId topic{};
    ErasedHandler handler;
    std::vector<void*> ring;  // depth messages, reserved
    std::size_t head = 0;     // oldest pending
    std::size_t count = 0;
  };

  struct Timer {
    ModuleSlot* owner = nullptr;
    TimeNs period_ns = 0;
    TimerHandler handler;
  };

  enum class EventKind : std::uint8_t { kMessage, kTimer, kHealth };
  struct Event {
    TimeNs t;
    std::uint64_t seq;
    EventKind kind;
    std::uint32_t index;  // subscription / timer / module index
    bool operator>(const Event& o) const { return t != o.t ? t > o.t : seq > o.seq; }
  };

  struct TopicState {
    const msgs::TopicInfo* info = nullptr;
    std::vector<Subscription*> subscribers;
    bool produced_in_graph = false;
    void* scratch = nullptr;          // decoded recorded input
    std::vector<std::byte> cdr;       // serialization buffer, max size
  };

  class Port final : public PublisherPort {
   public:
    Port(Impl& impl, msgs::TopicId topic) : impl_(impl), topic_(topic) {}
    Status publish(void* msg) override { return impl_.publish(topic_, msg); }

   private:
    Impl& impl_;
    msgs::TopicId topic_;
  };

  struct ModuleSlot final : ModuleHost {
    Impl* impl = nullptr;
    Module* module = nullptr;
    ModuleSpec spec{};
    std::size_t index = 0;
    HealthState health;
    msg::ModuleHealth health_msg;

    const Clock& clock() const override { return impl->clock; }
    Result<PublisherPort*> advertise(msgs::TopicId topic) override { return impl->advertise(topic); }
    Status subscribe(msgs::TopicId topic, std::size_t depth, ErasedHandler handler) override {
      return impl->subscribe(*this, topic, depth, std::move(handler));
    }
    Status add_timer(TimeNs period_ns, TimerHandler handler) override {
      if (period_ns == 0) return Status(ErrorCode::kInvalidArgument, std::string(spec.name) + ": timer period 0");
      impl->timers.push_back(std::make_unique<Timer>(Timer{this, period_ns, std::move(handler)}));
      return Status::ok();
    }
    void report_fault(Severity severity, std::uint16_t code, std::string_view text) override {
      health.record_fault(severity, code, text, impl->clock.now_ns());
    }
    void clear_fault() override { health.clear_fault(); }
  };

  Impl(const config::Config& cfg, ReplayOptions opts) : config(cfg), options(opts) {
    for (const msgs::TopicInfo& t : msgs::all_topics()) topics[static_cast<std::size_t>(t.id)].info = &t;
  }

  ~Impl() {
    for (auto& sub : subscriptions) {
      for (void* m : sub->ring) topics[static_cast<std::size_t>(sub->topic)].info->codec->destroy(m);
    }
    for (TopicState& t : topics) {
      if (t.scratch != nullptr) t.info->codec->destroy(t.scratch);
    }
  }

  TopicState& topic(msgs::TopicId id) { return topics[static_cast<std::size_t>(id)]; }

  Result<PublisherPort*> advertise(msgs::TopicId id) {
    if (configured) return Status(ErrorCode::kInternal, "advertise after configure");
    TopicState& t = topic(id);
    t.produced_in_graph = true;
    if (t.cdr.empty()) t.cdr.resize(t.info->codec->max_serialized_size());
    ports.push_back(std::make_unique<Port>(*this, id));
    return static_cast<PublisherPort*>(ports.back().get());
  }

  Status subscribe(ModuleSlot& owner, msgs::TopicId id, std::size_t depth, ErasedHandler handler) {
    if (configured) return Status(ErrorCode::kInternal, "subscribe after configure");
    if (depth == 0) return Status(ErrorCode::kInvalidArgument, std::string(owner.spec.name) + ": depth 0");
    TopicState& t = topic(id);
    auto sub = std::make_unique<Subscription>();
    sub->owner = &owner;
    sub->index = static_cast<std::uint32_t>(subscriptions.size());
    sub->topic = id;
    sub->handler = std::move(handler);
    sub->ring.reserve(depth);
    for (std::size_t i = 0; i < depth; ++i) {
      void* m = t.info->codec->create();
      t.info->codec->reserve(m);
      sub->ring.push_back(m);
    }
    if (t.scratch == nullptr) {
      t.scratch = t.info->codec->create();
      t.info->codec->reserve(t.scratch);
    }
    t.subscribers.push_back(sub.get());
    subscriptions.push_back(std::move(sub));
    return Status::ok();
  }

  void push_event(TimeNs t, EventKind kind, std::uint32_t index) {
    heap.push_back(Event{t, next_seq++, kind, index});
    std::push_heap(heap.begin(), heap.end(), std::greater<>());
  }

  // Copies msg into every subscriber's ring and queues a delivery at t.
  void fan_out(TopicState& t, const void* msg, TimeNs when) {
    for (Subscription* sub : t.subscribers) {
      if (sub->count == sub->ring.size() || heap.size() == heap.capacity()) {
        ++sub->owner->health.dropped_messages;
        ++stats.dropped;
        continue;
      }
      const std::size_t slot = (sub->head + sub->count) % sub->ring.size();
      t.info->codec->copy(msg, sub->ring[slot]);
      ++sub->count;
      push_event(when, EventKind::kMessage, sub->index);
    }
  }

  Status publish(msgs::TopicId id, void* msg) {
    TopicState& t = topic(id);
    const TimeNs now = clock.now_ns();
    t.info->codec->set_timestamp(msg, now);
    ++stats.outputs;
    if (!sinks.empty()) {
      Result<std::size_t> n = t.info->codec->serialize(msg, t.cdr);
      if (!n) return n.status();
      for (OutputSink* s : sinks) s->on_output(*t.info, msg, std::span<const std::byte>(t.cdr.data(), *n));
    }
    fan_out(t, msg, now);
    return Status::ok();
  }

  void dispatch(const Event& e) {
    clock.set(e.t);
    switch (e.kind) {
      case EventKind::kMessage: {
        Subscription& sub = *subscriptions[e.index];
        void* m = sub.ring[sub.head];
        const auto marker = static_cast<std::uint32_t>(sub.owner->index);
        InsnMarkers::enter(marker);
        const std::uint64_t cpu0_ns = thread_cpu_ns();
        sub.handler(m);
        const std::uint64_t cpu1_ns = thread_cpu_ns();
        InsnMarkers::leave(marker);
        if (cpu1_ns >= cpu0_ns) sub.owner->health.record_cpu(cpu1_ns - cpu0_ns);
        sub.head = (sub.head + 1) % sub.ring.size();
        --sub.count;
        sub.owner->health.record_step(0);
        ++stats.steps;
        break;
      }
      case EventKind::kTimer: {
        Timer& timer = *timers[e.index];
        const auto marker = static_cast<std::uint32_t>(timer.owner->index);
        InsnMarkers::enter(marker);
        const std::uint64_t cpu0_ns = thread_cpu_ns();
        timer.handler(e.t);
        const std::uint64_t cpu1_ns = thread_cpu_ns();
        InsnMarkers::leave(marker);
        if (cpu1_ns >= cpu0_ns) timer.owner->health.record_cpu(cpu1_ns - cpu0_ns);
        timer.owner->health.record_step(0);
        ++stats.steps;
        if (timers_running) push_event(e.t + timer.period_ns, EventKind::kTimer, e.index);
        break;
      }
      case EventKind::kHealth: {
        ModuleSlot& slot = *modules[e.index];
        slot.health.fill(slot.spec.name, e.t, slot.health_msg);
        const Status st = publish(msgs::TopicId::health, &slot.health_msg);
        if (!st) slot.health.record_fault(Severity::kError, 1, st.message(), e.t);
        if (timers_running) push_event(e.t + options.health_period_ns, EventKind::kHealth, e.index);
        break;
      }
    }
  }

  void start_timers(TimeNs t0) {
    if (timers_running) return;
    timers_running = true;
    stats.first_time_ns = t0;
    for (std::size_t i = 0; i < timers.size(); ++i) {
      push_event(t0 + timers[i]->period_ns, EventKind::kTimer, static_cast<std::uint32_t>(i));
    }
    for (std::size_t i = 0; i < modules.size(); ++i) {
      push_event(t0 + options.health_period_ns, EventKind::kHealth, static_cast<std::uint32_t>(i));
    }
  }

  void run_events_until(TimeNs until) {
    while (!heap.empty() && heap.front().t <= until) {
      std::pop_heap(heap.begin(), heap.end(), std::greater<>());
      const Event e = heap.back();
      heap.pop_back();
      dispatch(e);
    }
  }

  Status deliver_input(msgs::TopicId id, const void* msg_or_null, std::span<const std::byte> cdr, TimeNs t) {
    TopicState& ts = topic(id);
    if (ts.subscribers.empty() || ts.produced_in_graph) {
      ++stats.inputs_skipped;
      return Status::ok();
    }
    if (!timers_running) start_timers(t);
    // Events at or before t go first: at equal times, graph events precede inputs.
    run_events_until(t);
    clock.set(std::max(clock.now_ns(), t));
    const void* msg = msg_or_null;
    if (msg == nullptr) {
      const Status st = ts.info->codec->deserialize(cdr, ts.scratch);
      if (!st) {
        ++stats.inputs_corrupt;
        return Status(st.code(), std::string(ts.info->name) + ": " + st.message());
      }
      msg = ts.scratch;
    }
    ++stats.inputs_delivered;
    fan_out(ts, msg, clock.now_ns());
    // Deliver it, and whatever it makes at this instant, before returning.
    run_events_until(clock.now_ns());
    stats.last_time_ns = clock.now_ns();
    return Status::ok();
  }

  const config::Config& config;
  ReplayOptions options;
  SimClock clock;
  bool configured = false;
  bool timers_running = false;
  std::uint64_t next_seq = 0;
  std::vector<std::unique_ptr<ModuleSlot>> modules;
  std::vector<std::unique_ptr<Subscription>> subscriptions;
  std::vector<std::unique_ptr<Timer>> timers;
  std::vector<std::unique_ptr<Port>> ports;
  std::vector<std::unique_ptr<ModuleContext>> contexts;
  std::vector<OutputSink*> sinks;
  std::vector<Event> heap;
  std::array<TopicState, msgs::kTopicCount> topics{};
  ReplayStats stats;
};

ReplayScheduler::ReplayScheduler(const config::Config& config, ReplayOptions options)
    : impl_(std::make_unique<Impl>(config, options)) {}

// Modules may already be gone here (they are the caller's): stop() is the
// caller's to call, while they still exist.
ReplayScheduler::~ReplayScheduler() = default;

void ReplayScheduler::add_module(Module& module) {
  auto slot = std::make_unique<Impl::ModuleSlot>();
  slot->impl = impl_.get();
  slot->module = &module;
  slot->spec = module.spec();
  slot->index = impl_->modules.size();
  impl_->modules.push_back(std::move(slot));
}

void ReplayScheduler::add_sink(OutputSink& sink) { impl_->sinks.push_back(&sink); }

Status ReplayScheduler::configure() {
  Impl& im = *impl_;
  if (im.configured) return Status(ErrorCode::kInternal, "configure called twice");
  // The runtime itself publishes every module's health.
  Result<PublisherPort*> hp = im.advertise(msgs::TopicId::health);
  if (!hp) return hp.status();
  for (auto& slot : im.modules) {
    InsnMarkers::declare(static_cast<std::uint32_t>(slot->index), slot->spec.name);
    im.contexts.push_back(std::make_unique<ModuleContext>(*slot, im.config));
    Status st = configure_module(*slot->module, slot->spec, *im.contexts.back(), slot->health);
    if (!st) return st;
  }
  im.heap.reserve(im.options.max_pending_events + im.timers.size() + im.modules.size());
  for (auto& slot : im.modules) slot->health_msg = msg::ModuleHealth();
  im.configured = true;
  return Status::ok();
}

Status ReplayScheduler::run(InputSource& input, const std::function<void(TimeNs)>& progress) {
  Impl& im = *impl_;
  if (!im.configured) return Status(ErrorCode::kInternal, "run before configure");
  InputSource::Item item{};
  TimeNs next_progress = 0;
  Status first_error;
  while (input.next(item)) {
    Status st = im.deliver_input(item.topic, nullptr, item.cdr, item.log_time_ns);
    if (!st && first_error.is_ok()) first_error = st;  // a corrupt message is counted, replay goes on
    if (progress && im.clock.now_ns() >= next_progress) {
      progress(im.clock.now_ns());
      next_progress = im.clock.now_ns() + kNsPerSecond;
    }
  }
  const Status in = input.status();
  // Let the last inputs propagate and fire the timers due up to the last
  // input; ticks scheduled after it are dropped, so the run ends with the data.
  im.run_events_until(im.clock.now_ns());
  im.timers_running = false;
  std::erase_if(im.heap, [](const Impl::Event& e) { return e.kind != Impl::EventKind::kMessage; });
  std::make_heap(im.heap.begin(), im.heap.end(), std::greater<>());
  im.run_events_until(kNever);
  // One closing health message per module.
  for (auto& slot : im.modules) {
    slot->health.fill(slot->spec.name, im.clock.now_ns(), slot->health_msg);
    Status st = im.publish(msgs::TopicId::health, &slot->health_msg);
    if (!st && first_error.is_ok()) first_error = st;
  }
  im.run_events_until(kNever);
  im.stats.last_time_ns = im.clock.now_ns();
  if (!in) return in;
  if (im.stats.inputs_corrupt > 0) {
    return Status(ErrorCode::kCorrupt, std::to_string(im.stats.inputs_corrupt) +
                                           " recorded messages could not be decoded; first: " +
                                           first_error.message());
  }
  return first_error;
}

Status ReplayScheduler::inject(msgs::TopicId topic, const void* msg, TimeNs log_time_ns) {
  if (!impl_->configured) return Status(ErrorCode::kInternal, "inject before configure");
  return impl_->deliver_input(topic, msg, {}, log_time_ns);
}

void ReplayScheduler::run_until(TimeNs until_ns) {
  impl_->run_events_until(until_ns);
  if (impl_->clock.now_ns() < until_ns) impl_->clock.set(until_ns);
}

void ReplayScheduler::stop() {
  for (auto& slot : impl_->modules) {
    if (slot->health.state != msg::MODULE_STATE_STOPPED && impl_->configured) {
      slot->module->stop();
      slot->health.state = msg::MODULE_STATE_STOPPED;
    }
  }
}

const Clock& ReplayScheduler::clock() const { return impl_->clock; }
const ReplayStats& ReplayScheduler::stats() const { return impl_->stats; }
const HealthState& ReplayScheduler::health(std::size_t i) const { return impl_->modules[i]->health; }
std::size_t ReplayScheduler::module_count() const { return impl_->modules.size(); }

}  // namespace rivermap::runtime

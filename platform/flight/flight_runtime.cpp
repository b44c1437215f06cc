#include "platform/flight/flight_runtime.hpp"

#include <pthread.h>
#include <sched.h>
#include <sys/mman.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <limits>
#include <mutex>

#include "platform/runtime/alloc_hook.hpp"
#include "platform/runtime/configure_module.hpp"
#include "platform/runtime/insn_marker.hpp"
#include "platform/runtime/thread_cpu.hpp"

namespace rivermap::flight {

const ThreadEntry& thread_entry(runtime::ThreadClass thread) {
  for (const ThreadEntry& e : kThreadTable) {
    if (e.thread == thread) return e;
  }
  return kThreadTable.back();  // unreachable: the table covers every class
}

namespace {
constexpr TimeNs kNever = std::numeric_limits<TimeNs>::max();
// Stack touched at thread start so that its pages are committed (and, with
// mlockall, locked) before the first step.
constexpr std::size_t kStackPrefaultBytes = 64 * 1024;

using runtime::thread_cpu_ns;
}  // namespace

bool enter_driver_priority() {
  sched_param sp{};
  sp.sched_priority = kDriverFifoPriority;
  return pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp) == 0;
}

void leave_driver_priority() {
  sched_param sp{};
  sp.sched_priority = 0;
  (void)pthread_setschedparam(pthread_self(), SCHED_OTHER, &sp);  // lowering needs no privilege
}

struct FlightRuntime::Impl {
  struct Executor;

  struct ModuleSlot final : runtime::ModuleHost {
    Impl* impl = nullptr;
    runtime::Module* module = nullptr;
    runtime::ModuleSpec spec{};
    std::uint32_t index = 0;  // position in modules: the instruction counter's mark
    Executor* exec = nullptr;
    runtime::HealthState health;  // guarded by exec->mutex
    ModuleTiming timing;          // guarded by exec->mutex
    TimeNs last_miss_log_ns = 0;

    const Clock& clock() const override { return impl->clock; }
    Result<runtime::PublisherPort*> advertise(msgs::TopicId topic) override { return impl->advertise(*this, topic); }
    Status subscribe(msgs::TopicId topic, std::size_t depth, runtime::ErasedHandler handler) override {
      return impl->subscribe(*this, topic, depth, std::move(handler));
    }
    Status add_timer(TimeNs period_ns, runtime::TimerHandler handler) override {
      if (period_ns == 0) return Status(ErrorCode::kInvalidArgument, std::string(spec.name) + ": timer period 0");
      exec->timers.push_back(Timer{this, period_ns, 0, std::move(handler)});
      return Status::ok();
    }
    // Called from this module's own steps, on its executor thread.
    void report_fault(runtime::Severity severity, std::uint16_t code, std::string_view text) override {
      std::lock_guard<std::mutex> lock(exec->mutex);
      health.record_fault(severity, code, text, impl->clock.now_ns());
    }
    void clear_fault() override {
      std::lock_guard<std::mutex> lock(exec->mutex);
      health.clear_fault();
    }
  };

  struct Subscription {
    ModuleSlot* owner = nullptr;
    msgs::TopicId topic{};
    runtime::ErasedHandler handler;
    std::vector<void*> slots;           // depth messages, reserved
    std::vector<std::uint32_t> free;    // indices of free slots (capacity = depth)
  };

  struct Item {
    Subscription* sub;
    std::uint32_t slot;
  };

  struct Timer {
    ModuleSlot* owner;
    TimeNs period_ns;
    TimeNs next_due_ns;
    runtime::TimerHandler handler;
  };

  struct Executor {
    const ThreadEntry* entry = nullptr;
    std::vector<ModuleSlot*> modules;
    std::vector<Timer> timers;
    std::vector<Item> inbox;  // ring; capacity = sum of this executor's subscription depths
    std::size_t head = 0;
    std::size_t count = 0;
    bool stop = false;
    bool runs_health = false;
    std::mutex mutex;
    std::condition_variable cv;
    pthread_t thread{};
    bool started = false;
  };

  // Called on the owner's executor thread, from its steps.
  class Port final : public runtime::PublisherPort {
   public:
    Port(Impl& impl, msgs::TopicId topic, ModuleSlot& owner, OutputTiming& timing)
        : impl_(impl), topic_(topic), owner_(owner), timing_(timing) {}
    Status publish(void* msg) override {
      const msgs::TopicCodec& codec = *msgs::topic_info(topic_).codec;
      const TimeNs now = impl_.clock.now_ns();
      codec.set_timestamp(msg, now);
      const std::uint64_t sample = codec.timestamp_sample(msg);
      if (impl_.timing_on.load(std::memory_order_relaxed)) {
        std::lock_guard<std::mutex> lock(owner_.exec->mutex);
        if (sample == 0 || sample > now) {
          ++timing_.unstamped;
        } else {
          timing_.latency.add(now - sample);
        }
      }
      return impl_.participant.publish(topic_, msg);
    }

   private:
    Impl& impl_;
    msgs::TopicId topic_;
    ModuleSlot& owner_;
    OutputTiming& timing_;
  };

  Impl(const config::Config& cfg, dds::Participant& p, const SteadyClock& c, FlightOptions o)
      : config(cfg), participant(p), clock(c), options(o) {}

  ~Impl() {
    unsubscribe_all();
    for (auto& sub : subscriptions) {
      for (void* m : sub->slots) msgs::topic_info(sub->topic).codec->destroy(m);
    }
  }

  Executor& executor_for(runtime::ThreadClass thread) {
    for (auto& e : executors) {
      if (e->entry->thread == thread) return *e;
    }
    executors.push_back(std::make_unique<Executor>());
    executors.back()->entry = &thread_entry(thread);
    return *executors.back();
  }

  Result<runtime::PublisherPort*> advertise(ModuleSlot& owner, msgs::TopicId topic) {
    if (configured) return Status(ErrorCode::kInternal, "advertise after configure");
    ModuleTiming& t = owner.timing;
    std::size_t k = 0;
    while (k < t.output_count && t.outputs[k].topic != topic) ++k;
    if (k == t.output_count) {
      if (k == kMaxTimedOutputs) {
        return Status(ErrorCode::kInvalidArgument, std::string(owner.spec.name) + ": more than " +
                                                       std::to_string(kMaxTimedOutputs) + " output topics");
      }
      t.outputs[k].topic = topic;
      ++t.output_count;
    }
    runtime::RuntimeAllocationScope dds_entities;
    Status st = participant.ensure_writer(topic);
    if (!st) return st;
    if (std::find(produced.begin(), produced.end(), topic) == produced.end()) produced.push_back(topic);
    ports.push_back(std::make_unique<Port>(*this, topic, owner, t.outputs[k]));
    return static_cast<runtime::PublisherPort*>(ports.back().get());
  }

  Status subscribe(ModuleSlot& owner, msgs::TopicId topic, std::size_t depth, runtime::ErasedHandler handler) {
    if (configured) return Status(ErrorCode::kInternal, "subscribe after configure");
    if (depth == 0) return Status(ErrorCode::kInvalidArgument, std::string(owner.spec.name) + ": depth 0");
    const msgs::TopicCodec& codec = *msgs::topic_info(topic).codec;
    auto sub = std::make_unique<Subscription>();
    sub->owner = &owner;
    sub->topic = topic;
    sub->handler = std::move(handler);
    sub->slots.reserve(depth);
    sub->free.reserve(depth);
    for (std::size_t i = 0; i < depth; ++i) {
      void* m = codec.create();
      codec.reserve(m);
      sub->slots.push_back(m);
      sub->free.push_back(static_cast<std::uint32_t>(depth - 1 - i));
    }
    owner.exec->inbox.resize(owner.exec->inbox.size() + depth);
    Subscription* raw = sub.get();
    subscriptions.push_back(std::move(sub));
    if (std::find(consumed.begin(), consumed.end(), topic) == consumed.end()) consumed.push_back(topic);
    // Runs on a DDS thread: copy into a free slot and wake the executor.
    std::uint32_t reader_id = 0;
    runtime::RuntimeAllocationScope dds_entities;
    Status st = participant.subscribe(topic, [raw, &codec](const void* sample) {
      Executor& ex = *raw->owner->exec;
      {
        std::lock_guard<std::mutex> lock(ex.mutex);
        if (raw->free.empty()) {
          ++raw->owner->health.dropped_messages;
          return;
        }
        const std::uint32_t slot = raw->free.back();
        raw->free.pop_back();
        codec.copy(sample, raw->slots[slot]);
        ex.inbox[(ex.head + ex.count) % ex.inbox.size()] = Item{raw, slot};
        ++ex.count;
      }
      ex.cv.notify_one();
    }, &reader_id);
    if (st) reader_ids.push_back(reader_id);
    return st;
  }

  // Every executor ends after its step in progress. A DDS call may wait for
  // a lock that an executor thread holds, and that thread may be starved by
  // a busier one of higher priority on its core until that one stops; so
  // stop them all before any DDS call (unsubscribe) that could wait.
  void request_stop() {
    for (auto& ex : executors) {
      {
        std::lock_guard<std::mutex> lock(ex->mutex);
        ex->stop = true;
      }
      ex->cv.notify_all();
    }
  }

  void join_threads() {
    request_stop();
    for (auto& ex : executors) {
      if (!ex->started) continue;
      pthread_join(ex->thread, nullptr);
      ex->started = false;
    }
  }

  // No DDS callback may reach a subscription after this.
  void unsubscribe_all() {
    for (std::uint32_t id : reader_ids) {
      Status st = participant.unsubscribe(id);
      if (!st) note("unsubscribe: " + st.message());
    }
    reader_ids.clear();
  }

  void note(const std::string& text) {
    std::lock_guard<std::mutex> lock(notes_mutex);
    if (std::find(notes.begin(), notes.end(), text) != notes.end()) return;
    notes.push_back(text);
    std::fprintf(stderr, "rivermap flight: %s\n", text.c_str());
  }

  // Caller holds ex.mutex.
  void account_step(Executor& ex, ModuleSlot& slot, TimeNs cycle_ns, std::uint64_t cpu_ns, TimeNs lateness_ns) {
    slot.health.record_step(cycle_ns);
    slot.health.record_cpu(cpu_ns);
    if (timing_on.load(std::memory_order_relaxed)) {
      slot.timing.cycle.add(cycle_ns);
      slot.timing.cpu_ns += cpu_ns;
    }
    if (cycle_ns <= ex.entry->period_ns && lateness_ns <= ex.entry->period_ns) return;
    ++slot.health.deadline_misses;
    const TimeNs now = clock.now_ns();
    if (slot.last_miss_log_ns == 0 || now - slot.last_miss_log_ns >= kMissLogInterval) {
      slot.last_miss_log_ns = now;
      std::fprintf(stderr, "rivermap flight: %.*s missed its %llu ms deadline on %.*s (step %llu us, late %llu us); %llu misses so far\n",
                   static_cast<int>(slot.spec.name.size()), slot.spec.name.data(),
                   static_cast<unsigned long long>(ex.entry->period_ns / kNsPerMs),
                   static_cast<int>(ex.entry->name.size()), ex.entry->name.data(),
                   static_cast<unsigned long long>(cycle_ns / 1000), static_cast<unsigned long long>(lateness_ns / 1000),
                   static_cast<unsigned long long>(slot.health.deadline_misses));
    }
  }

  void publish_health(TimeNs now) {
    for (auto& slot : modules) {
      {
        std::lock_guard<std::mutex> lock(slot->exec->mutex);
        slot->health.fill(slot->spec.name, now, health_msg);
      }
      health_msg.timestamp(clock.now_ns());
      Status st = participant.publish(msgs::TopicId::health, &health_msg);
      if (!st) note("health publish failed: " + st.message());
    }
  }

  void setup_thread(Executor& ex) {
    volatile std::uint8_t prefault[kStackPrefaultBytes];
    std::memset(const_cast<std::uint8_t*>(prefault), 0, sizeof(prefault));
    pthread_setname_np(pthread_self(), std::string(ex.entry->name).c_str());
    if (!options.realtime) return;
    const long ncpu = sysconf(_SC_NPROCESSORS_ONLN);
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(static_cast<int>(ex.entry->cpu % std::max(1L, ncpu)), &set);
    if (int rc = pthread_setaffinity_np(pthread_self(), sizeof(set), &set); rc != 0) {
      note("CPU affinity refused (" + std::string(std::strerror(rc)) + "): threads float across cores");
    }
    sched_param sp{};
    sp.sched_priority = ex.entry->fifo_priority;
    if (int rc = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp); rc != 0) {
      note("SCHED_FIFO refused (" + std::string(std::strerror(rc)) +
           ", needs CAP_SYS_NICE): running with normal priorities");
    }
  }

  void run(Executor& ex) {
    setup_thread(ex);
    std::unique_lock<std::mutex> lock(ex.mutex);
    const TimeNs start = clock.now_ns();
    for (Timer& t : ex.timers) t.next_due_ns = start + t.period_ns;
    TimeNs next_health = start + options.health_period_ns;
    while (!ex.stop) {
      TimeNs next_due = ex.runs_health ? next_health : kNever;
      for (const Timer& t : ex.timers) next_due = std::min(next_due, t.next_due_ns);
      if (ex.count == 0) {
        auto ready = [&ex] { return ex.stop || ex.count > 0; };
        if (next_due == kNever) {
          ex.cv.wait(lock, ready);
        } else {
          const auto deadline = std::chrono::steady_clock::time_point(
              std::chrono::nanoseconds(static_cast<std::int64_t>(clock.to_monotonic_ns(next_due))));
          ex.cv.wait_until(lock, deadline, ready);
        }
      }
      if (ex.stop) break;
      if (ex.count > 0) {
        const Item item = ex.inbox[ex.head];
        ex.head = (ex.head + 1) % ex.inbox.size();
        --ex.count;
        lock.unlock();
        const TimeNs t0 = clock.now_ns();
        runtime::InsnMarkers::enter(item.sub->owner->index);
        const std::uint64_t c0 = thread_cpu_ns();
        item.sub->handler(item.sub->slots[item.slot]);
        const std::uint64_t dc = thread_cpu_ns() - c0;
        runtime::InsnMarkers::leave(item.sub->owner->index);
        const TimeNs dt = clock.now_ns() - t0;
        lock.lock();
        item.sub->free.push_back(item.slot);
        account_step(ex, *item.sub->owner, dt, dc, 0);
        continue;
      }
      const TimeNs now = clock.now_ns();
      for (Timer& t : ex.timers) {
        if (t.next_due_ns > now) continue;
        const TimeNs due = t.next_due_ns;
        lock.unlock();
        const TimeNs t0 = clock.now_ns();
        runtime::InsnMarkers::enter(t.owner->index);
        const std::uint64_t c0 = thread_cpu_ns();
        t.handler(due);
        const std::uint64_t dc = thread_cpu_ns() - c0;
        runtime::InsnMarkers::leave(t.owner->index);
        const TimeNs dt = clock.now_ns() - t0;
        lock.lock();
        account_step(ex, *t.owner, dt, dc, t0 - due);
        // A fixed-rate timer: the next tick keeps the phase; ticks missed
        // while late are skipped, not run in a burst.
        t.next_due_ns = due + t.period_ns;
        if (t.next_due_ns <= now) {
          const TimeNs skipped = (now - due) / t.period_ns;
          t.next_due_ns = due + (skipped + 1) * t.period_ns;
          t.owner->timing.ticks_skipped += static_cast<std::uint64_t>(skipped);
        }
      }
      if (ex.runs_health && next_health <= now) {
        lock.unlock();
        publish_health(now);
        lock.lock();
        next_health += options.health_period_ns;
        if (next_health <= now) next_health = now + options.health_period_ns;
      }
    }
  }

  static void* thread_main(void* arg) {
    auto* pair = static_cast<std::pair<Impl*, Executor*>*>(arg);
    pair->first->run(*pair->second);
    return nullptr;
  }

  const config::Config& config;
  dds::Participant& participant;
  const SteadyClock& clock;
  FlightOptions options;
  std::atomic<bool> timing_on{true};
  bool configured = false;
  bool memory_locked = false;
  bool started = false;
  bool stopped = false;
  std::vector<std::unique_ptr<ModuleSlot>> modules;
  std::vector<std::unique_ptr<runtime::ModuleContext>> contexts;
  std::vector<std::unique_ptr<Executor>> executors;
  std::vector<std::unique_ptr<Subscription>> subscriptions;
  std::vector<std::unique_ptr<Port>> ports;
  std::vector<std::pair<Impl*, Executor*>> thread_args;
  std::vector<std::uint32_t> reader_ids;
  std::vector<msgs::TopicId> produced, consumed;
  msg::ModuleHealth health_msg;  // system thread only
  mutable std::mutex notes_mutex;
  std::vector<std::string> notes;
};

FlightRuntime::FlightRuntime(const config::Config& config, dds::Participant& participant, const SteadyClock& clock,
                             FlightOptions options)
    : impl_(std::make_unique<Impl>(config, participant, clock, options)) {}

FlightRuntime::~FlightRuntime() {
  // Threads must not outlive the runtime; modules are the caller's, so their
  // stop() is left to an explicit stop().
  impl_->join_threads();
}

void FlightRuntime::add_module(runtime::Module& module) {
  auto slot = std::make_unique<Impl::ModuleSlot>();
  slot->impl = impl_.get();
  slot->module = &module;
  slot->spec = module.spec();
  slot->index = static_cast<std::uint32_t>(impl_->modules.size());
  slot->exec = &impl_->executor_for(slot->spec.thread);
  slot->timing.thread = *slot->exec->entry;
  slot->exec->modules.push_back(slot.get());
  impl_->modules.push_back(std::move(slot));
}

Status FlightRuntime::configure() {
  Impl& im = *impl_;
  if (im.configured) return Status(ErrorCode::kInternal, "configure called twice");
  im.executor_for(runtime::ThreadClass::kSystem).runs_health = true;
  if (Status st = im.participant.ensure_writer(msgs::TopicId::health); !st) return st;
  for (auto& slot : im.modules) {
    runtime::InsnMarkers::declare(slot->index, slot->spec.name);
    im.contexts.push_back(std::make_unique<runtime::ModuleContext>(*slot, im.config));
    Status st = runtime::configure_module(*slot->module, slot->spec, *im.contexts.back(), slot->health);
    if (!st) return st;
  }
  im.configured = true;
  return Status::ok();
}

void FlightRuntime::end_timing() { impl_->timing_on.store(false, std::memory_order_relaxed); }

void FlightRuntime::lock_memory() {
  Impl& im = *impl_;
  if (im.memory_locked || !im.options.realtime) return;
  im.memory_locked = true;
  if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) {
    im.note("mlockall refused (" + std::string(std::strerror(errno)) + ", needs CAP_IPC_LOCK): memory may be paged");
  }
}

Status FlightRuntime::start() {
  Impl& im = *impl_;
  if (!im.configured) return Status(ErrorCode::kInternal, "start before configure");
  if (im.started) return Status(ErrorCode::kInternal, "start called twice");
  im.started = true;
  lock_memory();
  im.thread_args.reserve(im.executors.size());
  for (auto& ex : im.executors) {
    im.thread_args.emplace_back(&im, ex.get());
    pthread_attr_t attr;
    pthread_attr_init(&attr);
    pthread_attr_setstacksize(&attr, ex->entry->stack_bytes);
    const int rc = pthread_create(&ex->thread, &attr, &Impl::thread_main, &im.thread_args.back());
    pthread_attr_destroy(&attr);
    if (rc != 0) {
      return Status(ErrorCode::kUnavailable,
                    "cannot start thread " + std::string(ex->entry->name) + ": " + std::strerror(rc));
    }
    ex->started = true;
  }
  return Status::ok();
}

void FlightRuntime::stop() {
  Impl& im = *impl_;
  if (im.stopped) return;
  im.stopped = true;
  im.request_stop();
  im.unsubscribe_all();  // a late sample still finds its slot: subscriptions live until ~Impl
  im.join_threads();
  for (auto& slot : im.modules) {
    if (!im.configured) break;
    slot->module->stop();
    std::lock_guard<std::mutex> lock(slot->exec->mutex);
    slot->health.state = msg::MODULE_STATE_STOPPED;
  }
}

std::size_t FlightRuntime::module_count() const { return impl_->modules.size(); }

runtime::HealthState FlightRuntime::health(std::size_t i) const {
  Impl::ModuleSlot& slot = *impl_->modules[i];
  std::lock_guard<std::mutex> lock(slot.exec->mutex);
  return slot.health;
}

ModuleTiming FlightRuntime::timing(std::size_t i) const {
  Impl::ModuleSlot& slot = *impl_->modules[i];
  std::lock_guard<std::mutex> lock(slot.exec->mutex);
  return slot.timing;
}

std::vector<std::string> FlightRuntime::notes() const {
  std::lock_guard<std::mutex> lock(impl_->notes_mutex);
  return impl_->notes;
}

std::vector<msgs::TopicId> FlightRuntime::produced_topics() const { return impl_->produced; }
std::vector<msgs::TopicId> FlightRuntime::consumed_topics() const { return impl_->consumed; }

}  // namespace rivermap::flight

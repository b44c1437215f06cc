#include "platform/dds/dds.hpp"

#include <atomic>

#include <fastdds/dds/domain/DomainParticipant.hpp>
#include <fastdds/dds/domain/DomainParticipantFactory.hpp>
#include <fastdds/dds/publisher/DataWriter.hpp>
#include <fastdds/dds/publisher/Publisher.hpp>
#include <fastdds/dds/subscriber/DataReader.hpp>
#include <fastdds/dds/subscriber/DataReaderListener.hpp>
#include <fastdds/dds/subscriber/SampleInfo.hpp>
#include <fastdds/dds/subscriber/Subscriber.hpp>
#include <fastdds/dds/topic/Topic.hpp>
#include <fastdds/dds/topic/TypeSupport.hpp>
#include <fastdds/rtps/transport/UDPv4TransportDescriptor.h>
#include <fastdds/rtps/transport/shared_mem/SharedMemTransportDescriptor.h>
#include <fastrtps/utils/IPLocator.h>

namespace rivermap::dds {

namespace fdds = eprosima::fastdds::dds;
namespace frtps = eprosima::fastrtps::rtps;

namespace {

constexpr std::uint32_t kInitialPeersRange = 32;

struct Qos {
  fdds::ReliabilityQosPolicyKind reliability;
  fdds::DurabilityQosPolicyKind durability;
  std::int32_t depth;
  std::uint32_t deadline_ms;
};

// The one place where a topic class becomes a QoS.
Qos qos_for(const msgs::TopicInfo& t) {
  switch (t.qos) {
    case msgs::QosClass::kSensor: return {fdds::BEST_EFFORT_RELIABILITY_QOS, fdds::VOLATILE_DURABILITY_QOS, 4, 0};
    case msgs::QosClass::kSensorLarge: return {fdds::BEST_EFFORT_RELIABILITY_QOS, fdds::VOLATILE_DURABILITY_QOS, 2, 0};
    case msgs::QosClass::kState: return {fdds::RELIABLE_RELIABILITY_QOS, fdds::VOLATILE_DURABILITY_QOS, 10, 0};
    case msgs::QosClass::kSafety:
      return {fdds::RELIABLE_RELIABILITY_QOS, fdds::VOLATILE_DURABILITY_QOS, 5, t.deadline_ms};
    case msgs::QosClass::kReliable: return {fdds::RELIABLE_RELIABILITY_QOS, fdds::VOLATILE_DURABILITY_QOS, 10, 0};
    case msgs::QosClass::kLatched: return {fdds::RELIABLE_RELIABILITY_QOS, fdds::TRANSIENT_LOCAL_DURABILITY_QOS, 16, 0};
  }
  return {fdds::RELIABLE_RELIABILITY_QOS, fdds::VOLATILE_DURABILITY_QOS, 10, 0};
}

// Samples an endpoint holds and preallocates: its history depth. With Fast
// DDS's default (allocated_samples = 100) a reader preallocates 100 payloads
// of the type's maximum size whatever its depth: one stereo-image writer and
// reader took 496 MB of heap, 33 MB with these limits (dds_test). Under
// mlockall all of it is resident: the realtime replay of the bundled mission
// peaked at 2159 MiB RSS before, 862 MiB after (process_peak_rss_bytes).
fdds::ResourceLimitsQosPolicy limits_for(const Qos& q) {
  fdds::ResourceLimitsQosPolicy r;
  r.max_samples = q.depth;
  r.max_instances = 1;  // keyless topics
  r.max_samples_per_instance = q.depth;
  r.allocated_samples = q.depth;
  return r;
}

eprosima::fastrtps::Duration_t to_duration(std::uint32_t ms) {
  return eprosima::fastrtps::Duration_t(static_cast<std::int32_t>(ms / 1000), (ms % 1000) * 1'000'000u);
}

class ReaderListener final : public fdds::DataReaderListener {
 public:
  ReaderListener(const msgs::TopicInfo& topic, SampleHandler handler) : topic_(topic), handler_(std::move(handler)) {
    sample_ = topic_.codec->create();
    topic_.codec->reserve(sample_);
  }
  ~ReaderListener() override { topic_.codec->destroy(sample_); }
  // Held while a callback runs; unsubscribe takes it to wait one out.
  std::mutex& mutex() { return mutex_; }
  void on_data_available(fdds::DataReader* reader) override {
    fdds::SampleInfo info;
    std::lock_guard<std::mutex> lock(mutex_);
    while (reader->take_next_sample(sample_, &info) == ReturnCode_t::RETCODE_OK) {
      if (info.valid_data) handler_(sample_);
    }
  }

 private:
  const msgs::TopicInfo& topic_;
  SampleHandler handler_;
  void* sample_ = nullptr;
  std::mutex mutex_;
};

}  // namespace

struct Participant::Impl {
  fdds::DomainParticipant* participant = nullptr;
  fdds::Publisher* publisher = nullptr;
  fdds::Subscriber* subscriber = nullptr;
  std::array<fdds::Topic*, msgs::kTopicCount> topics{};
  // Written once under `mutex`, read lock-free by publish() on any thread.
  std::array<std::atomic<fdds::DataWriter*>, msgs::kTopicCount> writers{};
  std::vector<fdds::DataReader*> readers;
  std::vector<std::unique_ptr<ReaderListener>> listeners;
  mutable std::mutex mutex;

  Result<fdds::Topic*> topic(msgs::TopicId id) {
    fdds::Topic*& t = topics[static_cast<std::size_t>(id)];
    if (t != nullptr) return t;
    const msgs::TopicInfo& info = msgs::topic_info(id);
    fdds::TypeSupport type(info.codec->make_type_support());
    if (participant->find_type(type.get_type_name()).empty()) {
      if (type.register_type(participant) != ReturnCode_t::RETCODE_OK) {
        return Status(ErrorCode::kInternal, "cannot register DDS type " + std::string(info.type_name));
      }
    }
    t = participant->create_topic(std::string(info.name), type.get_type_name(), fdds::TOPIC_QOS_DEFAULT);
    if (t == nullptr) return Status(ErrorCode::kInternal, "cannot create DDS topic " + std::string(info.name));
    return t;
  }
};

Result<DdsOptions> options_from_config(const config::Config& cfg) {
  Result<config::Section> s = cfg.section("dds", kDdsParams);
  if (!s) return s.status();
  DdsOptions o;
  o.domain_id = static_cast<std::uint32_t>(s->get_int("domain_id"));
  o.interfaces.assign(s->get_strings("interfaces").begin(), s->get_strings("interfaces").end());
  o.initial_peers.assign(s->get_strings("initial_peers").begin(), s->get_strings("initial_peers").end());
  o.shared_memory = s->get_bool("shared_memory");
  o.shm_segment_bytes = static_cast<std::uint32_t>(s->get_int("shm_segment_bytes"));
  for (const std::string& a : o.interfaces) {
    if (!frtps::IPLocator::isIPv4(a)) {
      return Status(ErrorCode::kConfig, "key 'dds.interfaces' entry '" + a + "' is not an IPv4 address");
    }
  }
  for (const std::string& a : o.initial_peers) {
    if (!frtps::IPLocator::isIPv4(a)) {
      return Status(ErrorCode::kConfig, "key 'dds.initial_peers' entry '" + a + "' is not an IPv4 address");
    }
  }
  return o;
}

Participant::Participant(DdsOptions options) : options_(std::move(options)), impl_(std::make_unique<Impl>()) {}

Result<std::unique_ptr<Participant>> Participant::create(const DdsOptions& options) {
  auto* factory = fdds::DomainParticipantFactory::get_instance();
  // An XML default profile, if the user set one, is the base...
  if (factory->load_profiles() != ReturnCode_t::RETCODE_OK) {
    return Status(ErrorCode::kConfig, "Fast DDS could not load its XML profiles (FASTRTPS_DEFAULT_PROFILES_FILE)");
  }
  fdds::DomainParticipantQos pqos = factory->get_default_participant_qos();
  pqos.name(options.participant_name);
  // ...and the confinement is applied on top of it.
  pqos.transport().use_builtin_transports = false;
  pqos.transport().user_transports.clear();
  auto udp = std::make_shared<eprosima::fastdds::rtps::UDPv4TransportDescriptor>();
  udp->interfaceWhiteList = options.interfaces;
  // Discovery probes participant ids 0..range-1 at each initial peer, and a
  // process never reuses a deleted participant's id: leave room for tools,
  // tests and several processes on one host.
  udp->maxInitialPeersRange = kInitialPeersRange;
  pqos.transport().user_transports.push_back(udp);
  if (options.shared_memory) {
    auto shm = std::make_shared<eprosima::fastdds::rtps::SharedMemTransportDescriptor>();
    shm->segment_size(options.shm_segment_bytes);
    shm->max_message_size(options.shm_segment_bytes);
    pqos.transport().user_transports.push_back(shm);
  }
  auto& builtin = pqos.wire_protocol().builtin;
  builtin.metatrafficMulticastLocatorList.clear();
  // Discovery listens on explicit unicast locators, one per whitelisted
  // interface (port 0: Fast DDS fills in the well-known metatraffic unicast
  // port of the domain and participant id). Clearing the multicast list alone
  // is not enough: when BOTH metatraffic lists are empty, Fast DDS 2.9 falls
  // back to its default metatraffic locators, which include the multicast
  // locator 239.255.0.1:7400+250*domain. It then binds UDP sockets to
  // 239.255.0.1 (besides 127.0.0.1) on that port and joins the group on the
  // whitelisted interface (seen in platform/dds/test/dds_test.cpp, which
  // checks /proc/self/net/udp and /proc/self/net/igmp). A non-empty
  // metatrafficUnicastLocatorList suppresses those defaults (Fast DDS docs,
  // "Disabling all multicast traffic"). Discovery then goes over UDP unicast
  // to the initial peers only; user data still uses shared memory and the
  // whitelisted UDP interfaces.
  builtin.metatrafficUnicastLocatorList.clear();
  for (const std::string& address : options.interfaces) {
    frtps::Locator_t loc;
    loc.kind = LOCATOR_KIND_UDPv4;
    frtps::IPLocator::setIPv4(loc, address);
    loc.port = 0;
    builtin.metatrafficUnicastLocatorList.push_back(loc);
  }
  builtin.initialPeersList.clear();
  for (const std::string& peer : options.initial_peers) {
    frtps::Locator_t loc;
    loc.kind = LOCATOR_KIND_UDPv4;
    frtps::IPLocator::setIPv4(loc, peer);
    builtin.initialPeersList.push_back(loc);
  }
  pqos.wire_protocol().default_multicast_locator_list.clear();
  // User-data unicast locators are left to Fast DDS, which derives them from
  // the transports (UDP on the whitelisted interfaces, shared memory); one
  // given by an XML profile could name another address, so it is dropped.
  pqos.wire_protocol().default_unicast_locator_list.clear();

  std::unique_ptr<Participant> p(new Participant(options));
  p->impl_->participant = factory->create_participant(options.domain_id, pqos);
  if (p->impl_->participant == nullptr) {
    return Status(ErrorCode::kUnavailable, "cannot create the DDS participant on domain " +
                                               std::to_string(options.domain_id));
  }
  p->impl_->publisher = p->impl_->participant->create_publisher(fdds::PUBLISHER_QOS_DEFAULT);
  p->impl_->subscriber = p->impl_->participant->create_subscriber(fdds::SUBSCRIBER_QOS_DEFAULT);
  if (p->impl_->publisher == nullptr || p->impl_->subscriber == nullptr) {
    return Status(ErrorCode::kInternal, "cannot create the DDS publisher/subscriber");
  }
  return p;
}

Participant::~Participant() {
  if (impl_->participant == nullptr) return;
  // Readers first: their listeners must not run while the rest goes away.
  for (fdds::DataReader* r : impl_->readers) {
    if (r == nullptr) continue;  // unsubscribed
    r->set_listener(nullptr);
    ReturnCode_t rc = impl_->subscriber->delete_datareader(r);
    (void)rc;  // nothing to do on teardown failure; the participant below takes the rest
  }
  ReturnCode_t rc = impl_->participant->delete_contained_entities();
  (void)rc;
  rc = fdds::DomainParticipantFactory::get_instance()->delete_participant(impl_->participant);
  (void)rc;
}

Status Participant::ensure_writer(msgs::TopicId id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  std::atomic<fdds::DataWriter*>& slot = impl_->writers[static_cast<std::size_t>(id)];
  if (slot.load(std::memory_order_acquire) != nullptr) return Status::ok();
  Result<fdds::Topic*> t = impl_->topic(id);
  if (!t) return t.status();
  const Qos q = qos_for(msgs::topic_info(id));
  fdds::DataWriterQos wq = fdds::DATAWRITER_QOS_DEFAULT;
  wq.reliability().kind = q.reliability;
  wq.durability().kind = q.durability;
  wq.history().kind = fdds::KEEP_LAST_HISTORY_QOS;
  wq.history().depth = q.depth;
  wq.resource_limits() = limits_for(q);
  if (q.deadline_ms > 0) wq.deadline().period = to_duration(q.deadline_ms);
  wq.endpoint().history_memory_policy = eprosima::fastrtps::rtps::PREALLOCATED_WITH_REALLOC_MEMORY_MODE;
  fdds::DataWriter* w = impl_->publisher->create_datawriter(*t, wq);
  if (w == nullptr) return Status(ErrorCode::kInternal, "cannot create DDS writer on " + std::string(msgs::topic_info(id).name));
  slot.store(w, std::memory_order_release);
  return Status::ok();
}

Status Participant::publish(msgs::TopicId id, const void* msg) {
  fdds::DataWriter* w = impl_->writers[static_cast<std::size_t>(id)].load(std::memory_order_acquire);
  if (w == nullptr) {
    Status st = ensure_writer(id);
    if (!st) return st;
    w = impl_->writers[static_cast<std::size_t>(id)].load(std::memory_order_acquire);
  }
  // DataWriter::write takes a non-const pointer but does not modify the sample.
  if (!w->write(const_cast<void*>(msg))) {
    return Status(ErrorCode::kUnavailable, "DDS write failed on " + std::string(msgs::topic_info(id).name));
  }
  return Status::ok();
}

Status Participant::subscribe(msgs::TopicId id, SampleHandler handler, std::uint32_t* reader_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Result<fdds::Topic*> t = impl_->topic(id);
  if (!t) return t.status();
  const msgs::TopicInfo& info = msgs::topic_info(id);
  const Qos q = qos_for(info);
  fdds::DataReaderQos rq = fdds::DATAREADER_QOS_DEFAULT;
  rq.reliability().kind = q.reliability;
  rq.durability().kind = q.durability;
  rq.history().kind = fdds::KEEP_LAST_HISTORY_QOS;
  rq.history().depth = q.depth;
  rq.resource_limits() = limits_for(q);
  if (q.deadline_ms > 0) rq.deadline().period = to_duration(q.deadline_ms);
  rq.endpoint().history_memory_policy = eprosima::fastrtps::rtps::PREALLOCATED_WITH_REALLOC_MEMORY_MODE;
  auto listener = std::make_unique<ReaderListener>(info, std::move(handler));
  fdds::DataReader* r = impl_->subscriber->create_datareader(*t, rq, listener.get());
  if (r == nullptr) return Status(ErrorCode::kInternal, "cannot create DDS reader on " + std::string(info.name));
  if (reader_id != nullptr) *reader_id = static_cast<std::uint32_t>(impl_->readers.size());
  impl_->readers.push_back(r);
  impl_->listeners.push_back(std::move(listener));
  return Status::ok();
}

Status Participant::unsubscribe(std::uint32_t reader_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  if (reader_id >= impl_->readers.size() || impl_->readers[reader_id] == nullptr) {
    return Status(ErrorCode::kInvalidArgument, "no DDS reader " + std::to_string(reader_id));
  }
  fdds::DataReader* r = impl_->readers[reader_id];
  r->set_listener(nullptr);
  { std::lock_guard<std::mutex> wait_for_callback(impl_->listeners[reader_id]->mutex()); }
  const ReturnCode_t rc = impl_->subscriber->delete_datareader(r);
  impl_->readers[reader_id] = nullptr;
  impl_->listeners[reader_id].reset();
  if (rc != ReturnCode_t::RETCODE_OK) return Status(ErrorCode::kInternal, "cannot delete DDS reader " + std::to_string(reader_id));
  return Status::ok();
}

int Participant::matched_readers(msgs::TopicId id) const {
  fdds::DataWriter* w = impl_->writers[static_cast<std::size_t>(id)].load(std::memory_order_acquire);
  if (w == nullptr) return 0;
  fdds::PublicationMatchedStatus s;
  if (w->get_publication_matched_status(s) != ReturnCode_t::RETCODE_OK) return 0;
  return s.current_count;
}

int Participant::matched_writers(msgs::TopicId id) const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  int n = 0;
  for (fdds::DataReader* r : impl_->readers) {
    if (r == nullptr) continue;
    if (r->get_topicdescription()->get_name() != msgs::topic_info(id).name) continue;
    fdds::SubscriptionMatchedStatus s;
    if (r->get_subscription_matched_status(s) == ReturnCode_t::RETCODE_OK) n += s.current_count;
  }
  return n;
}

}  // namespace rivermap::dds

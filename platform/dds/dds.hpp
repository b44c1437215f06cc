// Fast DDS 2.9 transport for the flight runtime and the tools.
//
// Confinement. By default a participant talks only on this host: the
// built-in transports are off, UDPv4 is allowed on the interface whitelist
// (127.0.0.1) only, shared memory carries local traffic, discovery uses
// unicast initial peers (127.0.0.1) and no multicast locators, so nothing
// binds or sends on another interface and no multicast leaves the host
// (tests/dds checks the sockets a live participant opened). A flight config
// names the autopilot link explicitly in its `dds` section.
//
// QoS is chosen per topic class here and nowhere else (see qos_for()).
// The XML default profile (FASTRTPS_DEFAULT_PROFILES_FILE) is loaded first
// with load_profiles(); the confinement above is then applied on top of
// get_default_participant_qos(), so a profile cannot widen it by accident.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "idl/topics.hpp"
#include "platform/config/config.hpp"
#include "platform/core/status.hpp"

namespace eprosima::fastdds::dds {
class DomainParticipant;
class Publisher;
class Subscriber;
class DataWriter;
class DataReader;
class Topic;
}  // namespace eprosima::fastdds::dds

namespace rivermap::dds {

struct DdsOptions {
  std::uint32_t domain_id = 0;
  std::vector<std::string> interfaces{"127.0.0.1"};     // UDPv4 whitelist
  std::vector<std::string> initial_peers{"127.0.0.1"};  // unicast discovery peers
  bool shared_memory = true;
  std::uint32_t shm_segment_bytes = 16u << 20;  // holds a full stereo pair
  std::string participant_name = "rivermap";
};

// The `dds` config section.
inline constexpr std::array<config::ParamSpec, 5> kDdsParams{{
    {.key = "domain_id", .type = config::ParamType::kInt, .unit = "1", .default_value = "0", .min = 0, .max = 232,
     .description = "DDS domain"},
    {.key = "interfaces", .type = config::ParamType::kStringList, .unit = "", .default_value = "[127.0.0.1]",
     .min_len = 1, .max_len = 8, .description = "IPv4 addresses DDS may bind and send on"},
    {.key = "initial_peers", .type = config::ParamType::kStringList, .unit = "", .default_value = "[127.0.0.1]",
     .min_len = 1, .max_len = 16, .description = "unicast discovery peers (no multicast discovery)"},
    {.key = "shared_memory", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
     .description = "shared-memory transport for same-host traffic"},
    {.key = "shm_segment_bytes", .type = config::ParamType::kInt, .unit = "bytes", .default_value = "16777216",
     .min = 524288, .max = 268435456, .description = "shared-memory segment per participant"},
}};

Result<DdsOptions> options_from_config(const config::Config& cfg);

// Called for each received sample (valid data only), on a DDS thread.
using SampleHandler = std::function<void(const void* msg)>;

class Participant {
 public:
  static Result<std::unique_ptr<Participant>> create(const DdsOptions& options);
  ~Participant();
  Participant(const Participant&) = delete;
  Participant& operator=(const Participant&) = delete;

  // One writer per topic per participant; the message is void* to the topic's type.
  Status publish(msgs::TopicId topic, const void* msg);
  Status ensure_writer(msgs::TopicId topic);
  // Registers a reader; handler gets each sample. The sample buffer is owned
  // by the reader and reused (no allocation per sample for bounded types).
  // reader_id (optional) receives a handle for unsubscribe().
  Status subscribe(msgs::TopicId topic, SampleHandler handler, std::uint32_t* reader_id = nullptr);
  // Deletes the reader; returns once no callback of it is running, so the
  // handler's captures may be destroyed afterwards.
  Status unsubscribe(std::uint32_t reader_id);
  // Writers matched to readers of this topic (any participant), for tests/tools.
  int matched_readers(msgs::TopicId topic) const;
  int matched_writers(msgs::TopicId topic) const;
  const DdsOptions& options() const { return options_; }

 private:
  struct Impl;
  explicit Participant(DdsOptions options);
  DdsOptions options_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace rivermap::dds

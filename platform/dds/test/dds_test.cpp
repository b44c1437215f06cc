// Tests of the Fast DDS participant: loopback round trips on a best-effort
// and a reliable topic, the confinement of every socket the process opens to
// 127.0.0.1 (and of multicast membership), and the `dds` config section.
//
// Every wait is bounded (kWaitLimit, polled every kPoll). Each test process
// uses its own domain, derived from its pid, so that parallel ctest runs
// (one process per test) do not discover each other.
//
// The tests of one process share a single pair of participants (Shared
// below). Fast DDS 2.9 does not reuse the participant ids of deleted
// participants within a process, and unicast discovery only looks for ids
// 0..3 on each initial peer (maxInitialPeersRange = 4), so a process that
// created a fresh pair per test would stop discovering from its third pair on.
#include "platform/dds/dds.hpp"
#include "platform/runtime/alloc_hook.hpp"

#include <gtest/gtest.h>
#include <malloc.h>
#include <unistd.h>

#include <atomic>
#include <bit>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <utility>
#include <vector>

namespace rivermap::dds {
namespace {

using namespace std::chrono_literals;

constexpr auto kWaitLimit = 10s;
constexpr auto kPoll = 10ms;

std::uint32_t test_domain() { return static_cast<std::uint32_t>(::getpid() % 200 + 10); }

DdsOptions loopback_options(const std::string& name) {
  DdsOptions o;
  o.domain_id = test_domain();
  o.participant_name = name;
  return o;
}

// Polls pred until it holds or kWaitLimit passed; returns its last value.
bool wait_for(const std::function<bool()>& pred) {
  const auto deadline = std::chrono::steady_clock::now() + kWaitLimit;
  while (!pred()) {
    if (std::chrono::steady_clock::now() >= deadline) return pred();
    std::this_thread::sleep_for(kPoll);
  }
  return true;
}

// Floats are compared by bit pattern: NaN (no return) must come back as the same NaN.
std::uint32_t bits(float f) { return std::bit_cast<std::uint32_t>(f); }

msg::LaserScan known_scan() {
  msg::LaserScan s;
  s.timestamp_sample(1'234'567'890'123'456'789ull);
  s.timestamp(1'234'567'890'123'999'000ull);
  s.scan_seq(424242u);
  s.sensor_time_ms(0x00ABCDEFu);
  s.angle_min_rad(-2.35619449f);
  s.angle_increment_rad(0.00436332313f);
  s.time_increment_ns(17361u);
  s.scan_period_ns(25'000'000u);
  s.range_min_m(0.1f);
  s.range_max_m(30.0f);
  s.ranges_m().resize(msg::LASER_SCAN_MAX_STEPS);
  s.intensities().resize(msg::LASER_SCAN_MAX_STEPS);
  for (std::size_t i = 0; i < msg::LASER_SCAN_MAX_STEPS; ++i) {
    s.ranges_m()[i] = 0.5f + 0.0271f * static_cast<float>(i);
    s.intensities()[i] = static_cast<float>((i * 37) % 4096);
  }
  s.ranges_m()[7] = std::numeric_limits<float>::quiet_NaN();
  s.ranges_m()[1080] = -0.0f;
  s.sweep_angle_start_rad(1.25f);
  s.sweep_angle_end_rad(1.3125f);
  s.status(0x0063u);
  return s;
}

void expect_same_scan(const msg::LaserScan& want, const msg::LaserScan& got) {
  EXPECT_EQ(got.timestamp_sample(), want.timestamp_sample());
  EXPECT_EQ(got.timestamp(), want.timestamp());
  EXPECT_EQ(got.scan_seq(), want.scan_seq());
  EXPECT_EQ(got.sensor_time_ms(), want.sensor_time_ms());
  EXPECT_EQ(bits(got.angle_min_rad()), bits(want.angle_min_rad()));
  EXPECT_EQ(bits(got.angle_increment_rad()), bits(want.angle_increment_rad()));
  EXPECT_EQ(got.time_increment_ns(), want.time_increment_ns());
  EXPECT_EQ(got.scan_period_ns(), want.scan_period_ns());
  EXPECT_EQ(bits(got.range_min_m()), bits(want.range_min_m()));
  EXPECT_EQ(bits(got.range_max_m()), bits(want.range_max_m()));
  ASSERT_EQ(got.ranges_m().size(), want.ranges_m().size());
  ASSERT_EQ(got.intensities().size(), want.intensities().size());
  std::size_t range_mismatches = 0;
  std::size_t intensity_mismatches = 0;
  for (std::size_t i = 0; i < want.ranges_m().size(); ++i) {
    range_mismatches += bits(got.ranges_m()[i]) != bits(want.ranges_m()[i]) ? 1 : 0;
    intensity_mismatches += bits(got.intensities()[i]) != bits(want.intensities()[i]) ? 1 : 0;
  }
  EXPECT_EQ(range_mismatches, 0u);
  EXPECT_EQ(intensity_mismatches, 0u);
  EXPECT_EQ(bits(got.sweep_angle_start_rad()), bits(want.sweep_angle_start_rad()));
  EXPECT_EQ(bits(got.sweep_angle_end_rad()), bits(want.sweep_angle_end_rad()));
  EXPECT_EQ(got.status(), want.status());
}

msg::VelocityLimits known_limits() {
  msg::VelocityLimits v;
  v.timestamp_sample(987'654'321'000ull);
  v.timestamp(987'654'399'000ull);
  v.frame(msg::FRAME_BODY_FRD);
  for (std::size_t i = 0; i < v.max_speed_m_s().size(); ++i) v.max_speed_m_s()[i] = 0.25f * static_cast<float>(i);
  v.increment_deg(5.0f);
  v.angle_offset_deg(-2.5f);
  v.max_speed_up_m_s(1.5f);
  v.max_speed_down_m_s(0.75f);
  v.detection_confidence(0.999f);
  v.obstacle_length_m(0.3f);
  v.reason(msg::LIMIT_REASON_DETECTION);
  v.fail_safe(true);
  return v;
}

void expect_same_limits(const msg::VelocityLimits& want, const msg::VelocityLimits& got) {
  EXPECT_EQ(got.timestamp_sample(), want.timestamp_sample());
  EXPECT_EQ(got.timestamp(), want.timestamp());
  EXPECT_EQ(got.frame(), want.frame());
  for (std::size_t i = 0; i < want.max_speed_m_s().size(); ++i) {
    EXPECT_EQ(bits(got.max_speed_m_s()[i]), bits(want.max_speed_m_s()[i])) << "sector " << i;
  }
  EXPECT_EQ(bits(got.increment_deg()), bits(want.increment_deg()));
  EXPECT_EQ(bits(got.angle_offset_deg()), bits(want.angle_offset_deg()));
  EXPECT_EQ(bits(got.max_speed_up_m_s()), bits(want.max_speed_up_m_s()));
  EXPECT_EQ(bits(got.max_speed_down_m_s()), bits(want.max_speed_down_m_s()));
  EXPECT_EQ(bits(got.detection_confidence()), bits(want.detection_confidence()));
  EXPECT_EQ(bits(got.obstacle_length_m()), bits(want.obstacle_length_m()));
  EXPECT_EQ(got.reason(), want.reason());
  EXPECT_EQ(got.fail_safe(), want.fail_safe());
}

// Counts the samples a reader delivers and keeps the newest (copied on the DDS thread).
template <typename T>
class Inbox {
 public:
  SampleHandler handler() {
    return [this](const void* m) {
      std::lock_guard<std::mutex> lock(mutex_);
      last_ = *static_cast<const T*>(m);
      ++count_;
    };
  }
  std::size_t count() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return count_;
  }
  T last() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return last_;
  }

 private:
  mutable std::mutex mutex_;
  std::size_t count_ = 0;
  T last_;
};

std::map<std::string, std::map<std::string, int>> igmp_groups();

// The participants of this test process, created on first use and deleted
// by the environment's TearDown. `pub` writes laser_scan and velocity_limits,
// which `sub` reads; `pub` also writes imu, which both read (an
// intra-participant and an inter-participant match).
struct Shared {
  // Multicast memberships of the network namespace before any participant existed.
  std::map<std::string, std::map<std::string, int>> igmp_before;
  Inbox<msg::LaserScan> scans;
  Inbox<msg::VelocityLimits> limits;
  Inbox<msg::Imu> imu_pub;
  Inbox<msg::Imu> imu_sub;
  // Declared after the inboxes: the readers go before the inboxes they fill.
  std::unique_ptr<Participant> pub;
  std::unique_ptr<Participant> sub;
};

std::unique_ptr<Shared>& shared_slot() {
  static std::unique_ptr<Shared> slot;
  return slot;
}

class DdsEnvironment final : public ::testing::Environment {
 public:
  void TearDown() override { shared_slot().reset(); }
};
[[maybe_unused]] ::testing::Environment* const kDdsEnvironment =
    ::testing::AddGlobalTestEnvironment(new DdsEnvironment);

// nullptr (with a test failure) when the participants cannot be set up.
Shared* shared() {
  std::unique_ptr<Shared>& slot = shared_slot();
  if (slot) return slot.get();
  auto s = std::make_unique<Shared>();
  s->igmp_before = igmp_groups();
  Result<std::unique_ptr<Participant>> pub = Participant::create(loopback_options("dds_test_pub"));
  Result<std::unique_ptr<Participant>> sub = Participant::create(loopback_options("dds_test_sub"));
  EXPECT_TRUE(pub.is_ok()) << pub.status().message();
  EXPECT_TRUE(sub.is_ok()) << sub.status().message();
  if (!pub.is_ok() || !sub.is_ok()) return nullptr;
  s->pub = std::move(*pub);
  s->sub = std::move(*sub);
  const bool ok = s->sub->subscribe(msgs::TopicId::laser_scan, s->scans.handler()).is_ok() &&
                  s->sub->subscribe(msgs::TopicId::velocity_limits, s->limits.handler()).is_ok() &&
                  s->pub->subscribe(msgs::TopicId::imu, s->imu_pub.handler()).is_ok() &&
                  s->sub->subscribe(msgs::TopicId::imu, s->imu_sub.handler()).is_ok() &&
                  s->pub->ensure_writer(msgs::TopicId::laser_scan).is_ok() &&
                  s->pub->ensure_writer(msgs::TopicId::velocity_limits).is_ok() &&
                  s->pub->ensure_writer(msgs::TopicId::imu).is_ok();
  EXPECT_TRUE(ok) << "cannot create the test readers and writers";
  if (!ok) return nullptr;
  slot = std::move(s);
  return slot.get();
}

bool matched(const Participant& pub, const Participant& sub, msgs::TopicId topic) {
  return pub.matched_readers(topic) >= 1 && sub.matched_writers(topic) >= 1;
}

TEST(DdsRoundTrip, LaserScanBestEffortOnLoopback) {
  Shared* s = shared();
  ASSERT_NE(s, nullptr);
  ASSERT_TRUE(wait_for([&] { return matched(*s->pub, *s->sub, msgs::TopicId::laser_scan); }))
      << "matched readers " << s->pub->matched_readers(msgs::TopicId::laser_scan) << ", matched writers "
      << s->sub->matched_writers(msgs::TopicId::laser_scan);

  const msg::LaserScan scan = known_scan();
  ASSERT_EQ(scan.ranges_m().size(), 1081u);
  const std::size_t before = s->scans.count();
  // Best effort: a sample sent right after matching may be lost, so publish until one arrives.
  int published = 0;
  const bool received = wait_for([&] {
    EXPECT_TRUE(s->pub->publish(msgs::TopicId::laser_scan, &scan).is_ok());
    ++published;
    return s->scans.count() > before;
  });
  ASSERT_TRUE(received) << "no scan received after " << published << " publications";
  expect_same_scan(scan, s->scans.last());
}

TEST(DdsRoundTrip, VelocityLimitsReliableOnLoopback) {
  Shared* s = shared();
  ASSERT_NE(s, nullptr);
  ASSERT_TRUE(wait_for([&] { return matched(*s->pub, *s->sub, msgs::TopicId::velocity_limits); }))
      << "matched readers " << s->pub->matched_readers(msgs::TopicId::velocity_limits) << ", matched writers "
      << s->sub->matched_writers(msgs::TopicId::velocity_limits);

  // Reliable: once matched, a single publication must arrive, exactly once.
  const msg::VelocityLimits limits = known_limits();
  const std::size_t before = s->limits.count();
  ASSERT_TRUE(s->pub->publish(msgs::TopicId::velocity_limits, &limits).is_ok());
  ASSERT_TRUE(wait_for([&] { return s->limits.count() > before; }));
  expect_same_limits(limits, s->limits.last());
  std::this_thread::sleep_for(50ms);
  EXPECT_EQ(s->limits.count(), before + 1);
}

// ---------------------------------------------------------------------------
// Socket confinement.

struct InetSocket {
  std::string table;   // "udp", "tcp6", ...
  std::string local;   // hex "0100007F:1CE8"
  std::string remote;  // hex
  std::string state;   // hex
};

std::string read_text(const std::string& path) {
  std::ifstream in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// Inodes of this process's sockets, from the /proc/self/fd symlinks "socket:[inode]".
std::set<std::string> process_socket_inodes() {
  std::set<std::string> inodes;
  std::error_code ec;
  for (const auto& entry : std::filesystem::directory_iterator("/proc/self/fd", ec)) {
    std::error_code link_ec;
    const std::string target = std::filesystem::read_symlink(entry.path(), link_ec).string();
    if (link_ec) continue;  // the directory iterator's own fd is gone by now
    constexpr std::string_view kPrefix = "socket:[";
    if (target.starts_with(kPrefix) && target.ends_with("]")) {
      inodes.insert(target.substr(kPrefix.size(), target.size() - kPrefix.size() - 1));
    }
  }
  return inodes;
}

// Rows of /proc/self/net/<table> whose inode is one of ours.
std::vector<InetSocket> process_inet_sockets(const std::set<std::string>& inodes) {
  std::vector<InetSocket> out;
  for (const char* table : {"udp", "udp6", "tcp", "tcp6", "raw", "raw6"}) {
    std::istringstream lines(read_text(std::string("/proc/self/net/") + table));
    std::string line;
    std::getline(lines, line);  // header
    while (std::getline(lines, line)) {
      std::istringstream f(line);
      // sl local_address rem_address st tx_queue:rx_queue tr:tm->when retrnsmt uid timeout inode
      std::string sl, local, remote, st, queues, timer, retr, uid, timeout, inode;
      if (!(f >> sl >> local >> remote >> st >> queues >> timer >> retr >> uid >> timeout >> inode)) continue;
      if (inodes.contains(inode)) out.push_back({table, local, remote, st});
    }
  }
  return out;
}

// /proc/self/net/igmp (per network namespace): device -> group (hex) -> users.
std::map<std::string, std::map<std::string, int>> igmp_groups() {
  std::map<std::string, std::map<std::string, int>> groups;
  std::istringstream lines(read_text("/proc/self/net/igmp"));
  std::string line;
  std::getline(lines, line);  // header
  std::string device;
  while (std::getline(lines, line)) {
    if (line.empty()) continue;
    std::istringstream f(line);
    if (line[0] != ' ' && line[0] != '\t') {
      // "1\tlo        :     1      V3"
      std::string idx;
      f >> idx >> device;
      if (!device.empty() && device.back() == ':') device.pop_back();
      groups[device];
    } else {
      // "\t\t\t\t010000E0     1 0:00000000\t\t0"
      std::string group;
      int users = 0;
      if (f >> group >> users) groups[device][group] = users;
    }
  }
  return groups;
}

std::string port_of(const std::string& hex_endpoint) {
  const std::size_t colon = hex_endpoint.find(':');
  if (colon == std::string::npos) return "?";
  return std::to_string(std::stoul(hex_endpoint.substr(colon + 1), nullptr, 16));
}

void log_command(const char* cmd) {
  FILE* p = ::popen(cmd, "r");
  if (p == nullptr) return;
  std::string text;
  char buf[512];
  while (std::fgets(buf, sizeof buf, p) != nullptr) text += buf;
  const int rc = ::pclose(p);
  std::printf("$ %s (exit %d)\n%s", cmd, rc, text.c_str());
}

// Heap bytes in use in the whole process (DDS allocates on its own threads).
std::uint64_t heap_in_use() {
  const struct mallinfo2 m = ::mallinfo2();
  return m.uordblks + m.hblkhd;
}

// A writer and a reader of the stereo pair, matched and carrying samples,
// hold about their history depth of samples at the type's maximum size (2
// of 4.7 MB each, plus one spare), not the reader's 100 of Fast DDS's
// default allocated_samples (496 MB here; under the flight runtime's
// mlockall every byte of it is resident).
TEST(DdsMemory, EndpointsPreallocateTheirDepthNotAHundredSamples) {
  Shared* s = shared();
  ASSERT_NE(s, nullptr);
  constexpr std::uint64_t kStereoMaxBytes = 2 * msg::IMAGE_MAX_BYTES + 4096;  // two images and their headers
  constexpr std::uint64_t kDepth = 2;                                         // kSensorLarge
  const std::uint64_t before = heap_in_use();
  Inbox<msg::StereoImage> pairs;
  ASSERT_TRUE(s->pub->ensure_writer(msgs::TopicId::stereo_image).is_ok());
  std::uint32_t reader = 0;
  ASSERT_TRUE(s->sub->subscribe(msgs::TopicId::stereo_image, pairs.handler(), &reader).is_ok());
  ASSERT_TRUE(wait_for([&] { return matched(*s->pub, *s->sub, msgs::TopicId::stereo_image); }));
  msg::StereoImage pair;
  pair.left().data().assign(64, 7);
  pair.right().data().assign(64, 9);
  int published = 0;
  const bool received = wait_for([&] {
    EXPECT_TRUE(s->pub->publish(msgs::TopicId::stereo_image, &pair).is_ok());
    return ++published >= 8 && pairs.count() >= 4;
  });
  const std::uint64_t used = heap_in_use() - before;
  // The inbox goes with this test: no callback may reach it afterwards.
  EXPECT_TRUE(s->sub->unsubscribe(reader).is_ok());
  ASSERT_TRUE(received) << pairs.count() << " pairs received of " << published;
  // Writer and reader histories, the listener's sample, the inbox's copy.
  EXPECT_LT(used, (2 * kDepth + 4) * kStereoMaxBytes);
  std::printf("stereo_image writer + reader, %d samples sent: %llu heap bytes\n", published,
              static_cast<unsigned long long>(used));
}

TEST(DdsConfinement, EverySocketIsBoundToLoopbackAndNoMulticastGroupIsJoined) {
  Shared* s = shared();
  ASSERT_NE(s, nullptr);
  const auto& igmp_before = s->igmp_before;
  // pub writes imu and reads it itself (intra-participant match); sub reads
  // it too (inter-participant match, which needs discovery over the wire).
  ASSERT_TRUE(wait_for([&] {
    return s->pub->matched_readers(msgs::TopicId::imu) >= 2 && s->pub->matched_writers(msgs::TopicId::imu) >= 1 &&
           s->sub->matched_writers(msgs::TopicId::imu) >= 1;
  })) << "pub: matched readers " << s->pub->matched_readers(msgs::TopicId::imu) << ", matched writers "
      << s->pub->matched_writers(msgs::TopicId::imu) << "; sub: matched writers "
      << s->sub->matched_writers(msgs::TopicId::imu);
  // Traffic flows, so that every lazily opened send channel exists too.
  msg::Imu imu;
  imu.sample_seq(7);
  const std::size_t before_pub = s->imu_pub.count();
  const std::size_t before_sub = s->imu_sub.count();
  ASSERT_TRUE(wait_for([&] {
    EXPECT_TRUE(s->pub->publish(msgs::TopicId::imu, &imu).is_ok());
    return s->imu_pub.count() > before_pub && s->imu_sub.count() > before_sub;
  }));

  const std::set<std::string> inodes = process_socket_inodes();
  const std::vector<InetSocket> sockets = process_inet_sockets(inodes);
  std::printf("process sockets: %zu (inet: %zu)\n", inodes.size(), sockets.size());
  for (const InetSocket& s : sockets) {
    std::printf("  %-5s local %s (port %s) remote %s state %s\n", s.table.c_str(), s.local.c_str(),
                port_of(s.local).c_str(), s.remote.c_str(), s.state.c_str());
  }
  log_command("ss -uanp 2>&1");
  log_command("ss -tanp 2>&1");

  // A participant that communicates has UDP sockets; if none were seen the
  // enumeration itself is broken and the checks below would prove nothing.
  std::size_t udp4 = 0;
  for (const InetSocket& s : sockets) udp4 += s.table == "udp" ? 1 : 0;
  EXPECT_GT(udp4, 0u) << "no UDPv4 socket found for this process: enumeration failed";

  for (const InetSocket& s : sockets) {
    EXPECT_TRUE(s.table == "udp" || s.table == "tcp")
        << s.table << " socket " << s.local << ": only IPv4 UDP/TCP sockets are expected";
    EXPECT_TRUE(s.local.starts_with("0100007F:"))
        << s.table << " socket bound to " << s.local << " (port " << port_of(s.local) << "), not 127.0.0.1";
    const std::string remote_addr = s.remote.substr(0, s.remote.find(':'));
    EXPECT_TRUE(s.remote == "00000000:0000" || remote_addr == "0100007F")
        << s.table << " socket " << s.local << " connected to " << s.remote << ", not loopback";
  }

  const auto igmp_after = igmp_groups();
  for (const auto& [device, groups] : igmp_after) {
    for (const auto& [group, users] : groups) {
      int users_before = 0;
      if (auto d = igmp_before.find(device); d != igmp_before.end()) {
        if (auto g = d->second.find(group); g != d->second.end()) users_before = g->second;
      }
      if (users > users_before) {
        std::printf("igmp: %s joined group %s (users %d -> %d)\n", device.c_str(), group.c_str(), users_before,
                    users);
      }
      if (device == "lo") continue;
      EXPECT_LE(users, users_before) << "multicast group " << group << " joined on " << device;
    }
  }
}

// ---------------------------------------------------------------------------
// The `dds` config section.

Status options_status(const std::string& yaml) {
  Result<config::Config> cfg = config::Config::load_string(yaml, "dds_test.yaml");
  if (!cfg) return cfg.status();
  Result<DdsOptions> o = options_from_config(*cfg);
  return o.status();
}

TEST(DdsOptions, InterfaceThatIsNotAnIpv4AddressIsRefused) {
  for (const char* bad : {"eth0", "300.1.1.1"}) {
    const Status st = options_status(std::string("dds:\n  interfaces: [") + bad + "]\n");
    ASSERT_FALSE(st.is_ok()) << bad << " was accepted";
    EXPECT_EQ(st.code(), ErrorCode::kConfig) << bad << ": " << st.message();
    EXPECT_NE(st.message().find("dds.interfaces"), std::string::npos) << st.message();
    EXPECT_NE(st.message().find(bad), std::string::npos) << st.message();
  }
}

TEST(DdsOptions, InitialPeerThatIsNotAnIpv4AddressIsRefused) {
  const Status st = options_status("dds:\n  initial_peers: [localhost]\n");
  ASSERT_FALSE(st.is_ok());
  EXPECT_EQ(st.code(), ErrorCode::kConfig);
  EXPECT_NE(st.message().find("dds.initial_peers"), std::string::npos) << st.message();
}

TEST(DdsOptions, DefaultsAreLoopback) {
  const config::Config cfg = config::Config::empty();
  Result<DdsOptions> o = options_from_config(cfg);
  ASSERT_TRUE(o.is_ok()) << o.status().message();
  EXPECT_EQ(o->interfaces, std::vector<std::string>{"127.0.0.1"});
  EXPECT_EQ(o->initial_peers, std::vector<std::string>{"127.0.0.1"});
  EXPECT_EQ(o->domain_id, 0u);
  EXPECT_TRUE(o->shared_memory);
  EXPECT_EQ(o->shm_segment_bytes, 16u << 20);
  // The struct's own defaults agree with the config defaults.
  const DdsOptions d;
  EXPECT_EQ(d.interfaces, o->interfaces);
  EXPECT_EQ(d.initial_peers, o->initial_peers);
  EXPECT_EQ(d.shared_memory, o->shared_memory);
  EXPECT_EQ(d.shm_segment_bytes, o->shm_segment_bytes);
}

TEST(DdsOptions, ExplicitAddressesAreTaken) {
  Result<config::Config> cfg =
      config::Config::load_string("dds:\n  domain_id: 42\n  interfaces: [127.0.0.1, 10.0.0.2]\n"
                                  "  initial_peers: [10.0.0.1]\n  shared_memory: false\n",
                                  "dds_test.yaml");
  ASSERT_TRUE(cfg.is_ok()) << cfg.status().message();
  Result<DdsOptions> o = options_from_config(*cfg);
  ASSERT_TRUE(o.is_ok()) << o.status().message();
  EXPECT_EQ(o->domain_id, 42u);
  EXPECT_EQ(o->interfaces, (std::vector<std::string>{"127.0.0.1", "10.0.0.2"}));
  EXPECT_EQ(o->initial_peers, std::vector<std::string>{"10.0.0.1"});
  EXPECT_FALSE(o->shared_memory);
}

}  // namespace
}  // namespace rivermap::dds

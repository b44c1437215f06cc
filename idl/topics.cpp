#include "idl/topics.hpp"

#include <array>
#include <exception>

#include <fastcdr/Cdr.h>
#include <fastcdr/FastBuffer.h>
#include <fastcdr/exceptions/Exception.h>

namespace rivermap::msgs {

// Defined in the generated idl_schemas.cpp.
std::string_view idl_schema_text(std::string_view idl_file);

namespace {

// Bounded sequences are grown to their bound once, so that copies and
// deserialization into the message never allocate afterwards.
template <typename T>
void reserve_sequences(T&) {}
void reserve_sequences(msg::LaserScan& m) {
  m.ranges_m().reserve(msg::LASER_SCAN_MAX_STEPS);
  m.intensities().reserve(msg::LASER_SCAN_MAX_STEPS);
}
void reserve_sequences(msg::ImagePlane& p) { p.data().reserve(msg::IMAGE_MAX_BYTES); }
void reserve_sequences(msg::Image& m) { reserve_sequences(m.plane()); }
void reserve_sequences(msg::StereoImage& m) {
  reserve_sequences(m.left());
  reserve_sequences(m.right());
}
void reserve_sequences(msg::PointCloud& m) { m.points().reserve(msg::POINT_CLOUD_MAX_POINTS); }
void reserve_sequences(msg::RiverProbabilityImage& m) {
  m.probability().reserve(msg::RIVER_IMAGE_MAX_PIXELS);
}
void reserve_sequences(msg::RiverMapTile& m) { m.cells().reserve(msg::RIVER_TILE_MAX_CELLS); }
void reserve_sequences(msg::GtObstacleList& m) { m.obstacles().reserve(msg::GT_MAX_OBSTACLES); }
void reserve_sequences(msg::GtRiverCenterline& m) { m.stations().reserve(msg::GT_MAX_STATIONS); }
void reserve_sequences(msg::GtRiverMask& m) { m.mask().reserve(msg::GT_MASK_MAX_PIXELS); }
void reserve_sequences(msg::GtCanopyGrid& m) {
  m.ground_m().reserve(msg::GT_CANOPY_MAX_CELLS);
  m.canopy_top_m().reserve(msg::GT_CANOPY_MAX_CELLS);
  m.clearance_m().reserve(msg::GT_CANOPY_MAX_CELLS);
}

constexpr std::size_t kEncapsulationBytes = 4;

template <typename T, typename PubSubT>
class Codec final : public TopicCodec {
 public:
  void* create() const override { return new T(); }
  void destroy(void* msg) const override { delete static_cast<T*>(msg); }
  void copy(const void* from, void* to) const override {
    *static_cast<T*>(to) = *static_cast<const T*>(from);
  }
  void reserve(void* msg) const override { reserve_sequences(*static_cast<T*>(msg)); }
  std::size_t max_serialized_size() const override {
    return T::getMaxCdrSerializedSize() + kEncapsulationBytes;
  }
  Result<std::size_t> serialize(const void* msg, std::span<std::byte> out) const override {
    try {
      eprosima::fastcdr::FastBuffer buffer(reinterpret_cast<char*>(out.data()), out.size());
      eprosima::fastcdr::Cdr cdr(buffer, eprosima::fastcdr::Cdr::LITTLE_ENDIANNESS,
                                 eprosima::fastcdr::Cdr::DDS_CDR);
      cdr.serialize_encapsulation();
      static_cast<const T*>(msg)->serialize(cdr);
      return cdr.getSerializedDataLength();
    } catch (const eprosima::fastcdr::exception::Exception& e) {
      return Status(ErrorCode::kCapacity, std::string("serialize: ") + e.what());
    }
  }
  Status deserialize(std::span<const std::byte> in, void* msg) const override {
    if (in.size() < kEncapsulationBytes) {
      return Status(ErrorCode::kCorrupt, "CDR payload shorter than its encapsulation header");
    }
    try {
      // FastBuffer takes a non-const pointer but deserialization only reads.
      eprosima::fastcdr::FastBuffer buffer(
          const_cast<char*>(reinterpret_cast<const char*>(in.data())), in.size());
      eprosima::fastcdr::Cdr cdr(buffer, eprosima::fastcdr::Cdr::DEFAULT_ENDIAN,
                                 eprosima::fastcdr::Cdr::DDS_CDR);
      cdr.read_encapsulation();
      static_cast<T*>(msg)->deserialize(cdr);
      return Status::ok();
    } catch (const eprosima::fastcdr::exception::Exception& e) {
      return Status(ErrorCode::kCorrupt, std::string("CDR: ") + e.what());
    } catch (const std::exception& e) {
      return Status(ErrorCode::kCorrupt, std::string("CDR: ") + e.what());
    }
  }
  std::uint64_t timestamp_sample(const void* msg) const override {
    return static_cast<const T*>(msg)->timestamp_sample();
  }
  std::uint64_t timestamp(const void* msg) const override {
    return static_cast<const T*>(msg)->timestamp();
  }
  void set_timestamp(void* msg, std::uint64_t t_ns) const override {
    static_cast<T*>(msg)->timestamp(t_ns);
  }
  eprosima::fastdds::dds::TopicDataType* make_type_support() const override { return new PubSubT(); }
};

#define RIVERMAP_TOPIC_CODEC(handle, type, file, name, qos, deadline) \
  const Codec<msg::type, msg::type##PubSubType> codec_##handle;
RIVERMAP_TOPICS(RIVERMAP_TOPIC_CODEC)
#undef RIVERMAP_TOPIC_CODEC

const std::array<TopicInfo, kTopicCount> kTopics{{
#define RIVERMAP_TOPIC_INFO(handle, type, file, name, qos, deadline)                                  \
  TopicInfo{TopicId::handle, name, "rivermap::msg::" #type, "rivermap::msg::dds_::" #type "_", #file, \
            QosClass::qos, deadline, &codec_##handle},
    RIVERMAP_TOPICS(RIVERMAP_TOPIC_INFO)
#undef RIVERMAP_TOPIC_INFO
}};

}  // namespace

std::span<const TopicInfo> all_topics() { return kTopics; }

const TopicInfo& topic_info(TopicId id) { return kTopics[static_cast<std::size_t>(id)]; }

const TopicInfo* find_topic(std::string_view name) {
  for (const TopicInfo& t : kTopics) {
    if (t.name == name) return &t;
  }
  return nullptr;
}

}  // namespace rivermap::msgs

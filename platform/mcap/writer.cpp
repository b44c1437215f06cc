// MCAP writer: see mcap.hpp for the file layout it produces.
#include <lz4frame.h>
#include <zstd.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <limits>
#include <map>
#include <new>

#include "platform/mcap/crc32.hpp"
#include "platform/mcap/mcap.hpp"
#include "platform/mcap/wire.hpp"

namespace rivermap::mcap {

std::string_view compression_name(Compression c) {
  switch (c) {
    case Compression::kNone: return "";
    case Compression::kZstd: return "zstd";
    case Compression::kLz4: return "lz4";
  }
  return "";
}

namespace {

struct ChunkIndexEntry {
  uint64_t start_time = 0, end_time = 0;
  uint64_t chunk_start = 0, chunk_length = 0;
  std::vector<std::pair<uint16_t, uint64_t>> message_index_offsets;
  uint64_t message_index_length = 0;
  uint64_t compressed_size = 0, uncompressed_size = 0;
};

struct SchemaRec {
  uint16_t id;
  std::string name, encoding, data;
};

struct ChannelRec {
  uint16_t id;
  uint16_t schema_id;
  std::string topic, encoding;
  std::vector<std::pair<std::string, std::string>> metadata;
};

void serialize_schema(wire::Out& o, const SchemaRec& s) {
  const auto h = o.begin_record(wire::kSchema);
  o.u16(s.id);
  o.str(s.name);
  o.str(s.encoding);
  o.str(s.data);  // uint32 length-prefixed bytes: same layout as a string
  o.end_record(h);
}

void serialize_channel(wire::Out& o, const ChannelRec& c) {
  const auto h = o.begin_record(wire::kChannel);
  o.u16(c.id);
  o.u16(c.schema_id);
  o.str(c.topic);
  o.str(c.encoding);
  const auto m = o.begin_u32_block();
  for (const auto& [k, v] : c.metadata) {
    o.str(k);
    o.str(v);
  }
  o.end_u32_block(m);
  o.end_record(h);
}

struct MetadataIndexEntry {
  uint64_t offset = 0, length = 0;  // length: the whole record, opcode and length prefix included
  std::string name;
};

}  // namespace

struct Writer::Impl {
  WriterOptions opts;
  std::FILE* file = nullptr;
  std::string path;
  Status failed;  // sticky first error
  uint64_t pos = 0;
  bool in_data_section = true;
  Crc32 data_crc;
  bool in_summary = false;
  Crc32 summary_crc;

  std::vector<SchemaRec> schemas;
  std::vector<ChannelRec> channels;
  std::vector<uint64_t> channel_counts;  // by channel id - 1

  // Open chunk.
  std::vector<std::byte> chunk;
  std::map<uint16_t, std::vector<std::pair<uint64_t, uint64_t>>> chunk_index;  // channel -> (time, offset)
  uint64_t chunk_start_time = 0, chunk_end_time = 0;
  bool chunk_has_messages = false;

  std::vector<ChunkIndexEntry> chunk_indexes;
  std::vector<MetadataIndexEntry> metadata_indexes;
  uint64_t message_count = 0;
  uint64_t start_time = 0, end_time = 0;

  std::vector<std::byte> scratch;       // record serialisation
  std::vector<std::byte> compressed;    // chunk compression output
  ZSTD_CCtx* zctx = nullptr;

  ~Impl() {
    if (zctx != nullptr) ZSTD_freeCCtx(zctx);
    if (file != nullptr) std::fclose(file);
  }

  Status emit(const void* p, std::size_t n) {
    if (n == 0) return Status::ok();
    if (std::fwrite(p, 1, n, file) != n) {
      failed = Status(ErrorCode::kIo, "mcap: write to '" + path + "' failed: " + std::strerror(errno));
      return failed;
    }
    if (in_data_section) data_crc.update(p, n);
    if (in_summary) summary_crc.update(p, n);
    pos += n;
    return Status::ok();
  }
  Status emit(const std::vector<std::byte>& b) { return emit(b.data(), b.size()); }

  Status check_usable() const {
    if (file == nullptr) return Status(ErrorCode::kInvalidArgument, "mcap: writer is not open");
    return failed;
  }

  Status compress_chunk(std::span<const std::byte> in, std::span<const std::byte>& out) {
    switch (opts.compression) {
      case Compression::kNone:
        out = in;
        return Status::ok();
      case Compression::kZstd: {
        if (zctx == nullptr) zctx = ZSTD_createCCtx();
        if (zctx == nullptr) return Status(ErrorCode::kInternal, "mcap: ZSTD_createCCtx failed");
        compressed.resize(ZSTD_compressBound(in.size()));
        const std::size_t n =
            ZSTD_compressCCtx(zctx, compressed.data(), compressed.size(), in.data(), in.size(), opts.compression_level);
        if (ZSTD_isError(n) != 0u)
          return Status(ErrorCode::kInternal, std::string("mcap: zstd compression failed: ") + ZSTD_getErrorName(n));
        out = std::span<const std::byte>(compressed.data(), n);
        return Status::ok();
      }
      case Compression::kLz4: {
        LZ4F_preferences_t prefs;
        std::memset(&prefs, 0, sizeof(prefs));
        prefs.frameInfo.blockSizeID = LZ4F_max4MB;
        prefs.frameInfo.contentSize = in.size();
        compressed.resize(LZ4F_compressFrameBound(in.size(), &prefs));
        const std::size_t n = LZ4F_compressFrame(compressed.data(), compressed.size(), in.data(), in.size(), &prefs);
        if (LZ4F_isError(n) != 0u)
          return Status(ErrorCode::kInternal, std::string("mcap: lz4 compression failed: ") + LZ4F_getErrorName(n));
        out = std::span<const std::byte>(compressed.data(), n);
        return Status::ok();
      }
    }
    return Status(ErrorCode::kUnsupported, "mcap: unknown compression");
  }

  Status flush_chunk() {
    if (!chunk_has_messages && chunk.empty()) return Status::ok();
    const uint32_t crc = crc32(chunk);
    std::span<const std::byte> body;
    if (Status s = compress_chunk(chunk, body); !s) {
      failed = s;
      return s;
    }
    const std::string_view cname = compression_name(opts.compression);

    ChunkIndexEntry ci;
    ci.start_time = chunk_has_messages ? chunk_start_time : 0;
    ci.end_time = chunk_has_messages ? chunk_end_time : 0;
    ci.chunk_start = pos;
    ci.compressed_size = body.size();
    ci.uncompressed_size = chunk.size();

    scratch.clear();
    wire::Out o(scratch);
    o.u8(wire::kChunk);
    const uint64_t content = 8 + 8 + 8 + 4 + 4 + cname.size() + 8 + body.size();
    o.u64(content);
    o.u64(ci.start_time);
    o.u64(ci.end_time);
    o.u64(chunk.size());
    o.u32(crc);
    o.str(cname);
    o.u64(body.size());
    if (Status s = emit(scratch); !s) return s;
    if (Status s = emit(body.data(), body.size()); !s) return s;
    ci.chunk_length = wire::kRecordPrefix + content;

    // Message indexes, one per channel present, ascending channel id.
    const uint64_t mi_start = pos;
    scratch.clear();
    for (const auto& [channel, entries] : chunk_index) {
      ci.message_index_offsets.emplace_back(channel, mi_start + scratch.size());
      const auto h = o.begin_record(wire::kMessageIndex);
      o.u16(channel);
      const auto arr = o.begin_u32_block();
      for (const auto& [t, off] : entries) {
        o.u64(t);
        o.u64(off);
      }
      o.end_u32_block(arr);
      o.end_record(h);
    }
    if (Status s = emit(scratch); !s) return s;
    ci.message_index_length = pos - mi_start;
    chunk_indexes.push_back(std::move(ci));

    chunk.clear();
    chunk_index.clear();
    chunk_has_messages = false;
    chunk_start_time = chunk_end_time = 0;
    return Status::ok();
  }

  Status finish() {
    if (Status s = flush_chunk(); !s) return s;
    // DataEnd: its CRC covers everything before it.
    scratch.clear();
    wire::Out o(scratch);
    {
      const uint32_t dcrc = data_crc.value();
      in_data_section = false;
      const auto h = o.begin_record(wire::kDataEnd);
      o.u32(dcrc);
      o.end_record(h);
    }
    if (Status s = emit(scratch); !s) return s;

    // Summary section, grouped by opcode.
    const uint64_t summary_start = pos;
    in_summary = true;
    struct Group {
      uint8_t op;
      uint64_t start, length;
    };
    std::vector<Group> groups;
    auto emit_group = [&](uint8_t op, const std::vector<std::byte>& bytes) -> Status {
      if (bytes.empty()) return Status::ok();
      groups.push_back({op, pos, bytes.size()});
      return emit(bytes);
    };

    scratch.clear();
    for (const auto& s : schemas) serialize_schema(o, s);
    if (Status s = emit_group(wire::kSchema, scratch); !s) return s;
    scratch.clear();
    for (const auto& c : channels) serialize_channel(o, c);
    if (Status s = emit_group(wire::kChannel, scratch); !s) return s;

    scratch.clear();
    {
      const auto h = o.begin_record(wire::kStatistics);
      o.u64(message_count);
      o.u16(static_cast<uint16_t>(schemas.size()));
      o.u32(static_cast<uint32_t>(channels.size()));
      o.u32(0);  // attachments
      o.u32(static_cast<uint32_t>(metadata_indexes.size()));
      o.u32(static_cast<uint32_t>(chunk_indexes.size()));
      o.u64(message_count > 0 ? start_time : 0);
      o.u64(message_count > 0 ? end_time : 0);
      const auto m = o.begin_u32_block();
      for (const auto& c : channels) {
        o.u16(c.id);
        o.u64(channel_counts[c.id - 1u]);
      }
      o.end_u32_block(m);
      o.end_record(h);
    }
    if (Status s = emit_group(wire::kStatistics, scratch); !s) return s;

    scratch.clear();
    for (const auto& ci : chunk_indexes) {
      const auto h = o.begin_record(wire::kChunkIndex);
      o.u64(ci.start_time);
      o.u64(ci.end_time);
      o.u64(ci.chunk_start);
      o.u64(ci.chunk_length);
      const auto m = o.begin_u32_block();
      for (const auto& [ch, off] : ci.message_index_offsets) {
        o.u16(ch);
        o.u64(off);
      }
      o.end_u32_block(m);
      o.u64(ci.message_index_length);
      o.str(compression_name(opts.compression));
      o.u64(ci.compressed_size);
      o.u64(ci.uncompressed_size);
      o.end_record(h);
    }
    if (Status s = emit_group(wire::kChunkIndex, scratch); !s) return s;

    scratch.clear();
    for (const auto& mi : metadata_indexes) {
      const auto h = o.begin_record(wire::kMetadataIndex);
      o.u64(mi.offset);
      o.u64(mi.length);
      o.str(mi.name);
      o.end_record(h);
    }
    if (Status s = emit_group(wire::kMetadataIndex, scratch); !s) return s;

    const uint64_t summary_offset_start = pos;
    scratch.clear();
    for (const auto& g : groups) {
      const auto h = o.begin_record(wire::kSummaryOffset);
      o.u8(g.op);
      o.u64(g.start);
      o.u64(g.length);
      o.end_record(h);
    }
    if (Status s = emit(scratch); !s) return s;

    // Footer: the summary CRC covers up to and including summary_offset_start.
    scratch.clear();
    o.u8(wire::kFooter);
    o.u64(wire::kFooterContent);
    o.u64(summary_start);
    o.u64(groups.empty() ? 0 : summary_offset_start);
    if (Status s = emit(scratch); !s) return s;
    in_summary = false;
    scratch.clear();
    o.u32(summary_crc.value());
    o.raw(wire::kMagic, wire::kMagicSize);
    if (Status s = emit(scratch); !s) return s;

    if (std::fflush(file) != 0) {
      failed = Status(ErrorCode::kIo, "mcap: flush of '" + path + "' failed: " + std::strerror(errno));
      return failed;
    }
    return Status::ok();
  }
};

Writer::Writer() = default;
Writer::Writer(Writer&&) noexcept = default;
Writer& Writer::operator=(Writer&& other) noexcept {
  if (this != &other) {
    if (is_open()) (void)close();
    impl_ = std::move(other.impl_);
  }
  return *this;
}
Writer::~Writer() {
  if (is_open()) (void)close();  // errors are ignored only here
}

bool Writer::is_open() const { return impl_ != nullptr && impl_->file != nullptr; }

Status Writer::open(const std::string& path, const WriterOptions& opts) {
  if (is_open()) return Status(ErrorCode::kInvalidArgument, "mcap: writer already open");
  try {
    auto impl = std::make_unique<Impl>();
    impl->opts = opts;
    impl->path = path;
    impl->file = std::fopen(path.c_str(), "wb");
    if (impl->file == nullptr) {
      const int e = errno;
      return Status(e == ENOENT ? ErrorCode::kNotFound : ErrorCode::kIo,
                    "mcap: cannot create '" + path + "': " + std::strerror(e));
    }
    std::setvbuf(impl->file, nullptr, _IOFBF, 1 << 16);
    std::vector<std::byte> b;
    wire::Out o(b);
    o.raw(wire::kMagic, wire::kMagicSize);
    const auto h = o.begin_record(wire::kHeader);
    o.str(opts.profile);
    o.str(opts.library);
    o.end_record(h);
    if (Status s = impl->emit(b); !s) return s;
    impl_ = std::move(impl);
    return Status::ok();
  } catch (const std::bad_alloc&) {
    return Status(ErrorCode::kCapacity, "mcap: out of memory");
  }
}

Result<uint16_t> Writer::add_schema(std::string_view name, std::string_view encoding, std::string_view data) {
  if (Status s = is_open() ? impl_->failed : Status(ErrorCode::kInvalidArgument, "mcap: writer is not open"); !s)
    return s;
  Impl& w = *impl_;
  if (w.schemas.size() >= std::numeric_limits<uint16_t>::max())
    return Status(ErrorCode::kCapacity, "mcap: too many schemas");
  if (data.size() > std::numeric_limits<uint32_t>::max())
    return Status(ErrorCode::kInvalidArgument, "mcap: schema data larger than 4 GiB");
  try {
    SchemaRec rec{static_cast<uint16_t>(w.schemas.size() + 1), std::string(name), std::string(encoding),
                  std::string(data)};
    w.scratch.clear();
    wire::Out o(w.scratch);
    serialize_schema(o, rec);
    if (Status s = w.emit(w.scratch); !s) return s;
    w.schemas.push_back(std::move(rec));
    return w.schemas.back().id;
  } catch (const std::bad_alloc&) {
    return Status(ErrorCode::kCapacity, "mcap: out of memory");
  }
}

Result<uint16_t> Writer::add_channel(uint16_t schema_id, std::string_view topic, std::string_view message_encoding,
                                     const std::vector<std::pair<std::string, std::string>>& metadata) {
  if (Status s = is_open() ? impl_->failed : Status(ErrorCode::kInvalidArgument, "mcap: writer is not open"); !s)
    return s;
  Impl& w = *impl_;
  if (schema_id > w.schemas.size())
    return Status(ErrorCode::kInvalidArgument, "mcap: unknown schema id " + std::to_string(schema_id));
  if (w.channels.size() >= std::numeric_limits<uint16_t>::max())
    return Status(ErrorCode::kCapacity, "mcap: too many channels");
  try {
    ChannelRec rec{static_cast<uint16_t>(w.channels.size() + 1), schema_id, std::string(topic),
                   std::string(message_encoding), metadata};
    w.scratch.clear();
    wire::Out o(w.scratch);
    serialize_channel(o, rec);
    if (Status s = w.emit(w.scratch); !s) return s;
    w.channels.push_back(std::move(rec));
    w.channel_counts.push_back(0);
    return w.channels.back().id;
  } catch (const std::bad_alloc&) {
    return Status(ErrorCode::kCapacity, "mcap: out of memory");
  }
}

Status Writer::write(uint16_t channel_id, uint32_t sequence, uint64_t log_time_ns, uint64_t publish_time_ns,
                     std::span<const std::byte> data) {
  if (!is_open()) return Status(ErrorCode::kInvalidArgument, "mcap: writer is not open");
  Impl& w = *impl_;
  if (!w.failed) return w.failed;
  if (channel_id == 0 || channel_id > w.channels.size())
    return Status(ErrorCode::kInvalidArgument, "mcap: unknown channel id " + std::to_string(channel_id));
  try {
    std::byte head[wire::kRecordPrefix + 2 + 4 + 8 + 8];
    auto put = [&head](std::size_t at, uint64_t v, int n) {
      for (int i = 0; i < n; ++i) head[at + static_cast<std::size_t>(i)] = std::byte(static_cast<uint8_t>(v >> (8 * i)));
    };
    head[0] = std::byte{wire::kMessage};
    put(1, 2 + 4 + 8 + 8 + data.size(), 8);
    put(9, channel_id, 2);
    put(11, sequence, 4);
    put(15, log_time_ns, 8);
    put(23, publish_time_ns, 8);
    const uint64_t offset_in_chunk = w.chunk.size();
    if (w.opts.use_chunks) {
      wire::Out o(w.chunk);
      o.raw(head, sizeof(head));
      o.raw(data.data(), data.size());
      w.chunk_index[channel_id].emplace_back(log_time_ns, offset_in_chunk);
      if (!w.chunk_has_messages) {
        w.chunk_start_time = w.chunk_end_time = log_time_ns;
        w.chunk_has_messages = true;
      } else {
        w.chunk_start_time = std::min(w.chunk_start_time, log_time_ns);
        w.chunk_end_time = std::max(w.chunk_end_time, log_time_ns);
      }
    } else {
      if (Status s = w.emit(head, sizeof(head)); !s) return s;
      if (Status s = w.emit(data.data(), data.size()); !s) return s;
    }
    if (w.message_count == 0) {
      w.start_time = w.end_time = log_time_ns;
    } else {
      w.start_time = std::min(w.start_time, log_time_ns);
      w.end_time = std::max(w.end_time, log_time_ns);
    }
    ++w.message_count;
    ++w.channel_counts[channel_id - 1u];
    if (w.opts.use_chunks && w.chunk.size() > w.opts.chunk_size_bytes) return w.flush_chunk();
    return Status::ok();
  } catch (const std::bad_alloc&) {
    return Status(ErrorCode::kCapacity, "mcap: out of memory");
  }
}

Status Writer::add_metadata(const std::string& name,
                            const std::vector<std::pair<std::string, std::string>>& entries) {
  if (!is_open()) return Status(ErrorCode::kInvalidArgument, "mcap: writer is not open");
  Impl& w = *impl_;
  if (!w.failed) return w.failed;
  constexpr uint64_t kMax = std::numeric_limits<uint32_t>::max();
  uint64_t map_bytes = 0;
  for (const auto& [k, v] : entries) {
    if (k.size() > kMax || v.size() > kMax)
      return Status(ErrorCode::kInvalidArgument, "mcap: metadata entry larger than 4 GiB");
    map_bytes += 8 + k.size() + v.size();
  }
  if (name.size() > kMax || map_bytes > kMax)
    return Status(ErrorCode::kInvalidArgument, "mcap: metadata record larger than 4 GiB");
  if (w.metadata_indexes.size() >= kMax) return Status(ErrorCode::kCapacity, "mcap: too many metadata records");
  try {
    // Metadata records live outside chunks: close the open one first.
    if (Status s = w.flush_chunk(); !s) return s;
    MetadataIndexEntry mi;
    mi.offset = w.pos;
    mi.name = name;
    w.scratch.clear();
    wire::Out o(w.scratch);
    const auto h = o.begin_record(wire::kMetadata);
    o.str(name);
    const auto m = o.begin_u32_block();
    for (const auto& [k, v] : entries) {
      o.str(k);
      o.str(v);
    }
    o.end_u32_block(m);
    o.end_record(h);
    mi.length = w.scratch.size();
    if (Status s = w.emit(w.scratch); !s) return s;
    w.metadata_indexes.push_back(std::move(mi));
    return Status::ok();
  } catch (const std::bad_alloc&) {
    return Status(ErrorCode::kCapacity, "mcap: out of memory");
  }
}

Status Writer::flush() {
  if (!is_open()) return Status(ErrorCode::kInvalidArgument, "mcap: writer is not open");
  Impl& w = *impl_;
  if (!w.failed) return w.failed;
  try {
    if (Status s = w.flush_chunk(); !s) return s;
  } catch (const std::bad_alloc&) {
    return Status(ErrorCode::kCapacity, "mcap: out of memory");
  }
  if (std::fflush(w.file) != 0) {
    w.failed = Status(ErrorCode::kIo, "mcap: flush of '" + w.path + "' failed: " + std::strerror(errno));
    return w.failed;
  }
  return Status::ok();
}

Status Writer::close() {
  if (!is_open()) return Status(ErrorCode::kInvalidArgument, "mcap: writer is not open");
  Impl& w = *impl_;
  Status result = w.failed;
  if (result) {
    try {
      result = w.finish();
    } catch (const std::bad_alloc&) {
      result = Status(ErrorCode::kCapacity, "mcap: out of memory");
    }
  }
  const int rc = std::fclose(w.file);
  w.file = nullptr;
  if (rc != 0 && result) result = Status(ErrorCode::kIo, "mcap: close of '" + w.path + "' failed: " + std::strerror(errno));
  impl_.reset();
  return result;
}

}  // namespace rivermap::mcap

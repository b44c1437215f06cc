// MCAP reader: see mcap.hpp for what it accepts and how it recovers.
#include <fcntl.h>
#include <lz4frame.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zstd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <exception>
#include <map>
#include <new>

#include "platform/mcap/crc32.hpp"
#include "platform/mcap/mcap.hpp"
#include "platform/mcap/wire.hpp"

namespace rivermap::mcap {
namespace {

constexpr std::size_t kMessageHead = 2 + 4 + 8 + 8;
constexpr int64_t kNoChunk = -1;

struct Entry {
  uint64_t log_time;
  uint64_t publish_time;
  uint64_t data_offset;  // within the file (kNoChunk) or within the uncompressed chunk
  uint64_t data_length;
  int64_t chunk;
  uint32_t sequence;
  uint16_t channel;
};

struct ChunkSlot {
  Compression compression = Compression::kNone;
  uint64_t records_offset = 0;  // file offset of the (compressed) records
  uint64_t compressed_size = 0;
  uint64_t uncompressed_size = 0;
  std::unique_ptr<std::byte[]> resident;  // decompressed records, when kept
};

struct Stats {
  uint64_t message_count = 0;
  uint64_t start_time = 0, end_time = 0;
  std::map<uint16_t, uint64_t> per_channel;
};

std::string offset_str(uint64_t v) { return std::to_string(v); }

bool parse_schema(std::span<const std::byte> content, SchemaInfo& out) {
  wire::In in(content);
  return in.u16(out.id) && in.str(out.name) && in.str(out.encoding) && in.str(out.data);
}

bool parse_channel(std::span<const std::byte> content, ChannelInfo& out) {
  wire::In in(content);
  wire::In meta;
  if (!(in.u16(out.id) && in.u16(out.schema_id) && in.str(out.topic) && in.str(out.message_encoding) &&
        in.u32_block(meta)))
    return false;
  out.metadata.clear();
  while (!meta.empty()) {
    std::pair<std::string, std::string> kv;
    if (!meta.str(kv.first) || !meta.str(kv.second)) return false;
    out.metadata.push_back(std::move(kv));
  }
  return true;
}

// Every length is bounds-checked by wire::In; trailing bytes after the map are
// ignored (room for future fields, as for the other records).
bool parse_metadata(std::span<const std::byte> content, MetadataRecord& out) {
  wire::In in(content);
  wire::In map;
  if (!(in.str(out.name) && in.u32_block(map))) return false;
  out.entries.clear();
  while (!map.empty()) {
    std::pair<std::string, std::string> kv;
    if (!map.str(kv.first) || !map.str(kv.second)) return false;
    out.entries.push_back(std::move(kv));
  }
  return true;
}

struct MetadataIndexInfo {
  uint64_t offset = 0, length = 0;
  std::string name;
};

}  // namespace

struct Reader::Impl {
  ReaderOptions opts;
  std::vector<std::byte> file;
  std::map<uint16_t, SchemaInfo> schema_map;
  std::map<uint16_t, ChannelInfo> channel_map;
  std::vector<SchemaInfo> schemas;
  std::vector<ChannelInfo> channels;
  std::map<uint64_t, MetadataRecord> metadata_map;  // file offset -> record
  std::vector<MetadataIndexInfo> metadata_indexes;  // from an intact summary
  std::vector<MetadataRecord> metadata;
  std::string profile, library;
  RecoveryReport report;
  Stats summary_stats, scan_stats;
  bool have_summary_stats = false;

  std::vector<ChunkSlot> chunks;
  std::vector<Entry> entries;
  uint64_t resident_bytes = 0;
  std::size_t cursor = 0;
  Status last_status;

  int64_t cache_chunk = kNoChunk;
  std::unique_ptr<std::byte[]> cache;
  uint64_t cache_capacity = 0;

  ZSTD_DCtx* zctx = nullptr;
  LZ4F_dctx* lctx = nullptr;

  ~Impl() {
    if (zctx != nullptr) ZSTD_freeDCtx(zctx);
    if (lctx != nullptr) LZ4F_freeDecompressionContext(lctx);
  }

  std::span<const std::byte> bytes() const { return file; }

  void note(const std::string& s) {
    if (!report.detail.empty()) report.detail += "; ";
    report.detail += s;
  }

  // ---- decompression ------------------------------------------------------
  Status decompress(Compression c, std::span<const std::byte> src, std::byte* dst, uint64_t dst_size) {
    if (c == Compression::kZstd) {
      if (zctx == nullptr) zctx = ZSTD_createDCtx();
      if (zctx == nullptr) return Status(ErrorCode::kInternal, "ZSTD_createDCtx failed");
      const std::size_t n = ZSTD_decompressDCtx(zctx, dst, dst_size, src.data(), src.size());
      if (ZSTD_isError(n) != 0u) return Status(ErrorCode::kCorrupt, std::string("zstd: ") + ZSTD_getErrorName(n));
      if (n != dst_size) return Status(ErrorCode::kCorrupt, "zstd: decompressed size differs from uncompressed_size");
      return Status::ok();
    }
    if (c == Compression::kLz4) {
      if (lctx == nullptr) {
        if (LZ4F_isError(LZ4F_createDecompressionContext(&lctx, LZ4F_VERSION)) != 0u) {
          lctx = nullptr;
          return Status(ErrorCode::kInternal, "LZ4F_createDecompressionContext failed");
        }
      }
      LZ4F_resetDecompressionContext(lctx);
      std::byte dummy{};
      std::byte* out_base = dst_size == 0 ? &dummy : dst;
      std::size_t in_pos = 0;
      uint64_t out_pos = 0;
      while (in_pos < src.size()) {
        std::size_t in_n = src.size() - in_pos;
        std::size_t out_n = static_cast<std::size_t>(dst_size - out_pos);
        const std::size_t r = LZ4F_decompress(lctx, out_base + out_pos, &out_n, src.data() + in_pos, &in_n, nullptr);
        if (LZ4F_isError(r) != 0u) return Status(ErrorCode::kCorrupt, std::string("lz4: ") + LZ4F_getErrorName(r));
        in_pos += in_n;
        out_pos += out_n;
        if (r == 0) continue;  // frame complete; another may follow
        if (in_n == 0 && out_n == 0) return Status(ErrorCode::kCorrupt, "lz4: output larger than uncompressed_size");
        if (in_pos == src.size()) return Status(ErrorCode::kCorrupt, "lz4: frame ends early");
      }
      if (out_pos != dst_size) return Status(ErrorCode::kCorrupt, "lz4: decompressed size differs from uncompressed_size");
      return Status::ok();
    }
    return Status(ErrorCode::kInternal, "decompress called for an uncompressed chunk");
  }

  // Bytes of chunk `i`'s uncompressed records (decompressing into the cache if needed).
  Result<std::span<const std::byte>> chunk_data(int64_t i) {
    ChunkSlot& c = chunks[static_cast<std::size_t>(i)];
    if (c.compression == Compression::kNone) return bytes().subspan(c.records_offset, c.uncompressed_size);
    if (c.resident) return std::span<const std::byte>(c.resident.get(), c.uncompressed_size);
    if (cache_chunk != i) {
      cache_chunk = kNoChunk;
      if (cache_capacity < c.uncompressed_size) {
        cache = std::make_unique_for_overwrite<std::byte[]>(c.uncompressed_size);
        cache_capacity = c.uncompressed_size;
      }
      if (Status s = decompress(c.compression, bytes().subspan(c.records_offset, c.compressed_size), cache.get(),
                                c.uncompressed_size);
          !s)
        return Status(s.code(), "mcap: chunk " + std::to_string(i) + " failed on re-read: " + s.message());
      cache_chunk = i;
    }
    return std::span<const std::byte>(cache.get(), c.uncompressed_size);
  }

  // ---- summary ------------------------------------------------------------
  // Returns true when the footer and summary are intact and were loaded.
  // `why` is set when a summary exists but cannot be used. `summary_start`
  // receives the footer's summary_start (0 if none).
  bool load_summary(std::string& why, uint64_t& summary_start_out) {
    const auto b = bytes();
    const std::size_t size = b.size();
    summary_start_out = 0;
    constexpr std::size_t kFooterRecord = wire::kRecordPrefix + wire::kFooterContent;
    if (size < wire::kMagicSize * 2 + kFooterRecord) return false;
    if (std::memcmp(b.data() + size - wire::kMagicSize, wire::kMagic, wire::kMagicSize) != 0) return false;
    const std::size_t footer_pos = size - wire::kMagicSize - kFooterRecord;
    wire::In f(b.subspan(footer_pos, kFooterRecord));
    uint8_t op = 0;
    uint64_t len = 0, summary_start = 0, summary_offset_start = 0;
    uint32_t crc = 0;
    if (!f.u8(op) || !f.u64(len) || !f.u64(summary_start) || !f.u64(summary_offset_start) || !f.u32(crc)) return false;
    if (op != wire::kFooter || len != wire::kFooterContent) {
      why = "footer record malformed";
      return false;
    }
    if (summary_start == 0) return false;  // the file has no summary
    if (summary_start < wire::kMagicSize || summary_start > footer_pos ||
        (summary_offset_start != 0 && (summary_offset_start < summary_start || summary_offset_start > footer_pos))) {
      why = "footer offsets out of range";
      return false;
    }
    if (crc != 0) {
      const std::size_t crc_end = footer_pos + wire::kRecordPrefix + 16;
      const uint32_t got = crc32(b.subspan(summary_start, crc_end - summary_start));
      if (got != crc) {
        why = "summary CRC mismatch";
        return false;
      }
    }
    const std::size_t end = summary_offset_start != 0 ? summary_offset_start : footer_pos;
    wire::In in(b.subspan(summary_start, end - summary_start));
    std::map<uint16_t, SchemaInfo> sm;
    std::map<uint16_t, ChannelInfo> cm;
    Stats st;
    bool have_stats = false;
    std::vector<MetadataIndexInfo> mis;
    while (!in.empty()) {
      uint8_t rop = 0;
      uint64_t rlen = 0;
      std::span<const std::byte> content;
      if (!in.u8(rop) || !in.u64(rlen) || rlen > in.remaining() || !in.bytes(static_cast<std::size_t>(rlen), content)) {
        why = "summary record overruns the summary section";
        return false;
      }
      if (rop == wire::kSchema) {
        SchemaInfo s;
        if (!parse_schema(content, s)) {
          why = "malformed summary Schema record";
          return false;
        }
        if (s.id != 0) sm.emplace(s.id, std::move(s));
      } else if (rop == wire::kChannel) {
        ChannelInfo c;
        if (!parse_channel(content, c)) {
          why = "malformed summary Channel record";
          return false;
        }
        cm.emplace(c.id, std::move(c));
      } else if (rop == wire::kStatistics) {
        wire::In s(content);
        uint16_t schema_count = 0;
        uint32_t channel_count = 0, attachment_count = 0, metadata_count = 0, chunk_count = 0;
        wire::In counts;
        if (!(s.u64(st.message_count) && s.u16(schema_count) && s.u32(channel_count) && s.u32(attachment_count) &&
              s.u32(metadata_count) && s.u32(chunk_count) && s.u64(st.start_time) && s.u64(st.end_time) &&
              s.u32_block(counts))) {
          why = "malformed Statistics record";
          return false;
        }
        while (!counts.empty()) {
          uint16_t ch = 0;
          uint64_t n = 0;
          if (!counts.u16(ch) || !counts.u64(n)) {
            why = "malformed Statistics channel_message_counts";
            return false;
          }
          st.per_channel[ch] = n;
        }
        have_stats = true;
      } else if (rop == wire::kMetadataIndex) {
        wire::In m(content);
        MetadataIndexInfo mi;
        if (!(m.u64(mi.offset) && m.u64(mi.length) && m.str(mi.name))) {
          why = "malformed MetadataIndex record";
          return false;
        }
        mis.push_back(std::move(mi));
      }
      // ChunkIndex and other summary records are not needed: chunks are found by the scan.
    }
    for (auto& [id, s] : sm) schema_map.insert_or_assign(id, std::move(s));
    for (auto& [id, c] : cm) channel_map.insert_or_assign(id, std::move(c));
    if (have_stats) {
      summary_stats = std::move(st);
      have_summary_stats = true;
    }
    metadata_indexes = std::move(mis);
    summary_start_out = summary_start;
    return true;
  }

  // ---- data section scan --------------------------------------------------
  void add_schema(SchemaInfo s) {
    if (s.id != 0) schema_map.try_emplace(s.id, std::move(s));
  }
  void add_channel(ChannelInfo c) { channel_map.try_emplace(c.id, std::move(c)); }

  bool message_entry(std::span<const std::byte> content, uint64_t content_offset, int64_t chunk, Entry& e) {
    wire::In in(content);
    if (!(in.u16(e.channel) && in.u32(e.sequence) && in.u64(e.log_time) && in.u64(e.publish_time))) return false;
    e.data_offset = content_offset + kMessageHead;
    e.data_length = content.size() - kMessageHead;
    e.chunk = chunk;
    return true;
  }

  void lose_chunk(uint64_t at, const std::string& why) {
    ++report.chunks_lost;
    note("chunk at offset " + offset_str(at) + " lost: " + why);
  }

  void process_chunk(uint64_t record_pos, uint64_t content_pos, std::span<const std::byte> content) {
    wire::In in(content);
    uint64_t start = 0, end = 0, usize = 0, records_len = 0;
    uint32_t crc = 0;
    std::string comp;
    std::span<const std::byte> records;
    if (!(in.u64(start) && in.u64(end) && in.u64(usize) && in.u32(crc) && in.str(comp) && in.u64(records_len) &&
          records_len <= in.remaining())) {
      lose_chunk(record_pos, "malformed chunk header");
      return;
    }
    const uint64_t records_pos = content_pos + in.pos();
    (void)in.bytes(static_cast<std::size_t>(records_len), records);
    ChunkSlot slot;
    if (comp.empty()) {
      slot.compression = Compression::kNone;
    } else if (comp == "zstd") {
      slot.compression = Compression::kZstd;
    } else if (comp == "lz4") {
      slot.compression = Compression::kLz4;
    } else {
      lose_chunk(record_pos, "unsupported compression '" + comp + "'");
      return;
    }
    if (usize > opts.max_chunk_uncompressed_bytes) {
      lose_chunk(record_pos, "uncompressed_size " + std::to_string(usize) + " above the reader's limit");
      return;
    }
    slot.records_offset = records_pos;
    slot.compressed_size = records_len;
    slot.uncompressed_size = usize;
    std::span<const std::byte> data;
    if (slot.compression == Compression::kNone) {
      if (records_len != usize) {
        lose_chunk(record_pos, "uncompressed chunk with records length != uncompressed_size");
        return;
      }
      data = records;
    } else {
      if (slot.compression == Compression::kZstd) {
        const unsigned long long declared = ZSTD_getFrameContentSize(records.data(), records.size());
        if (declared == ZSTD_CONTENTSIZE_ERROR) {
          lose_chunk(record_pos, "not a zstd frame");
          return;
        }
        if (declared != ZSTD_CONTENTSIZE_UNKNOWN && declared > usize) {
          lose_chunk(record_pos, "zstd frame larger than uncompressed_size");
          return;
        }
      }
      slot.resident = std::make_unique_for_overwrite<std::byte[]>(usize);
      if (Status s = decompress(slot.compression, records, slot.resident.get(), usize); !s) {
        lose_chunk(record_pos, s.message());
        return;
      }
      data = std::span<const std::byte>(slot.resident.get(), usize);
    }
    if (crc != 0 && crc32(data) != crc) {
      lose_chunk(record_pos, "uncompressed_crc mismatch");
      return;
    }
    // Parse the inner records; the chunk counts only if all of them are well formed.
    const int64_t chunk_id = static_cast<int64_t>(chunks.size());
    std::vector<Entry> found;
    std::vector<SchemaInfo> new_schemas;
    std::vector<ChannelInfo> new_channels;
    wire::In r(data);
    while (!r.empty()) {
      uint8_t op = 0;
      uint64_t len = 0;
      std::span<const std::byte> c;
      if (!r.u8(op) || !r.u64(len) || len > r.remaining()) {
        lose_chunk(record_pos, "inner record overruns the chunk");
        return;
      }
      const uint64_t at = r.pos();
      (void)r.bytes(static_cast<std::size_t>(len), c);
      if (op == wire::kMessage) {
        Entry e{};
        if (!message_entry(c, at, chunk_id, e)) {
          lose_chunk(record_pos, "malformed Message record");
          return;
        }
        found.push_back(e);
      } else if (op == wire::kSchema) {
        SchemaInfo s;
        if (!parse_schema(c, s)) {
          lose_chunk(record_pos, "malformed Schema record");
          return;
        }
        new_schemas.push_back(std::move(s));
      } else if (op == wire::kChannel) {
        ChannelInfo ch;
        if (!parse_channel(c, ch)) {
          lose_chunk(record_pos, "malformed Channel record");
          return;
        }
        new_channels.push_back(std::move(ch));
      }
    }
    for (auto& s : new_schemas) add_schema(std::move(s));
    for (auto& c : new_channels) add_channel(std::move(c));
    entries.insert(entries.end(), found.begin(), found.end());
    if (slot.resident) {
      if (resident_bytes + usize <= opts.resident_decompressed_budget_bytes) {
        resident_bytes += usize;
      } else {
        slot.resident.reset();
      }
    }
    chunks.push_back(std::move(slot));
  }

  void mark_truncated(uint64_t at, const std::string& what) {
    report.truncated = true;
    report.bytes_unreadable = bytes().size() - at;
    note(what + " at offset " + offset_str(at) + ": file ends early (" + std::to_string(report.bytes_unreadable) +
         " bytes unreadable)");
  }

  // Walks [pos, limit) record by record. Returns the offset where it stopped.
  // limit == file size means "up to the end of the file" (a record crossing
  // it is truncation); a smaller limit is the summary start (crossing it is
  // corruption).
  void scan(uint64_t limit) {
    const auto b = bytes();
    const uint64_t size = b.size();
    uint64_t pos = wire::kMagicSize;
    bool first = true;
    bool data_end = false;
    while (pos < limit) {
      const uint64_t left = limit - pos;
      if (left < wire::kRecordPrefix) {
        if (limit == size) {
          if (b[pos] == std::byte{wire::kChunk}) ++report.chunks_lost;
          mark_truncated(pos, b[pos] == std::byte{wire::kChunk} ? "chunk cut short" : "record header cut short");
        } else {
          report.bytes_unreadable += left;
          note("data section: " + std::to_string(left) + " stray bytes before the summary");
        }
        return;
      }
      wire::In h(b.subspan(pos, wire::kRecordPrefix));
      uint8_t op = 0;
      uint64_t len = 0;
      (void)h.u8(op);
      (void)h.u64(len);
      if (len > left - wire::kRecordPrefix) {
        if (limit == size) {
          if (op == wire::kChunk) {
            ++report.chunks_lost;
          }
          mark_truncated(pos, op == wire::kChunk ? "chunk cut short" : "record cut short");
        } else {
          report.bytes_unreadable += left;
          note("data section record at offset " + offset_str(pos) + " overruns the summary");
        }
        return;
      }
      const uint64_t content_pos = pos + wire::kRecordPrefix;
      const auto content = b.subspan(content_pos, len);
      if (first && op != wire::kHeader) note("first record is not a Header");
      switch (op) {
        case wire::kHeader: {
          wire::In in(content);
          if (!first || !in.str(profile) || !in.str(library)) note("unexpected or malformed Header record");
          break;
        }
        case wire::kSchema: {
          SchemaInfo s;
          if (parse_schema(content, s)) {
            add_schema(std::move(s));
          } else {
            note("malformed Schema record at offset " + offset_str(pos));
          }
          break;
        }
        case wire::kChannel: {
          ChannelInfo c;
          if (parse_channel(content, c)) {
            add_channel(std::move(c));
          } else {
            note("malformed Channel record at offset " + offset_str(pos));
          }
          break;
        }
        case wire::kMessage: {
          Entry e{};
          if (message_entry(content, content_pos, kNoChunk, e)) {
            entries.push_back(e);
          } else {
            note("malformed Message record at offset " + offset_str(pos));
          }
          break;
        }
        case wire::kChunk:
          process_chunk(pos, content_pos, content);
          break;
        case wire::kMetadata: {
          MetadataRecord m;
          if (parse_metadata(content, m)) {
            metadata_map.try_emplace(pos, std::move(m));
          } else {
            note("malformed Metadata record at offset " + offset_str(pos));
          }
          break;
        }
        case wire::kDataEnd: {
          wire::In in(content);
          uint32_t crc = 0;
          if (in.u32(crc) && crc != 0 && crc32(b.subspan(0, pos)) != crc) {
            report.data_crc_mismatch = true;
            note("data section CRC mismatch");
          }
          data_end = true;
          break;
        }
        case wire::kFooter:
          // No DataEnd: a file that skipped it. Check the closing magic.
          if (size - (content_pos + len) < wire::kMagicSize ||
              std::memcmp(b.data() + content_pos + len, wire::kMagic, wire::kMagicSize) != 0)
            mark_truncated(content_pos + len, "closing magic");
          return;
        default:
          break;  // MessageIndex, Attachment, unknown: nothing to keep
      }
      first = false;
      pos = content_pos + len;
      if (data_end) break;
    }
    if (!data_end) {
      if (limit == size && !report.truncated) mark_truncated(pos, "data section");
      return;
    }
    if (limit != size) return;  // summary already loaded and verified
    // No usable summary: walk the rest to tell truncation from corruption.
    while (true) {
      const uint64_t left = size - pos;
      if (left < wire::kRecordPrefix) {
        mark_truncated(pos, "summary record");
        return;
      }
      wire::In h(b.subspan(pos, wire::kRecordPrefix));
      uint8_t op = 0;
      uint64_t len = 0;
      (void)h.u8(op);
      (void)h.u64(len);
      if (len > left - wire::kRecordPrefix) {
        mark_truncated(pos, "summary record cut short");
        return;
      }
      pos += wire::kRecordPrefix + len;
      if (op == wire::kFooter) {
        if (size - pos < wire::kMagicSize || std::memcmp(b.data() + pos, wire::kMagic, wire::kMagicSize) != 0)
          mark_truncated(pos, "closing magic");
        return;
      }
    }
  }

  Status load() {
    const auto b = bytes();
    if (b.size() < wire::kMagicSize) {
      if (b.empty() || std::memcmp(b.data(), wire::kMagic, b.size()) == 0)
        return Status(ErrorCode::kTruncated, "mcap: " + std::to_string(b.size()) +
                                                 " bytes, shorter than the 8-byte magic");
      return Status(ErrorCode::kCorrupt, "mcap: not an MCAP file (bad magic)");
    }
    if (std::memcmp(b.data(), wire::kMagic, wire::kMagicSize) != 0)
      return Status(ErrorCode::kCorrupt, "mcap: not an MCAP file (bad magic)");

    std::string why;
    uint64_t summary_start = 0;
    report.summary_present = load_summary(why, summary_start);
    if (!why.empty()) note("summary unusable (" + why + "), statistics computed from a linear scan");
    scan(report.summary_present ? summary_start : b.size());

    std::stable_sort(entries.begin(), entries.end(),
                     [](const Entry& a, const Entry& c) { return a.log_time < c.log_time; });
    for (const Entry& e : entries) {
      if (scan_stats.message_count == 0) {
        scan_stats.start_time = scan_stats.end_time = e.log_time;
      } else {
        scan_stats.start_time = std::min(scan_stats.start_time, e.log_time);
        scan_stats.end_time = std::max(scan_stats.end_time, e.log_time);
      }
      ++scan_stats.message_count;
      ++scan_stats.per_channel[e.channel];
    }
    schemas.clear();
    for (auto& [id, s] : schema_map) schemas.push_back(s);
    channels.clear();
    for (auto& [id, c] : channel_map) channels.push_back(c);
    if (report.summary_present) metadata_from_index();
    metadata.clear();
    for (auto& [off, m] : metadata_map) metadata.push_back(m);
    return Status::ok();
  }

  // Metadata records named by the summary's MetadataIndex that the scan did
  // not reach (it stopped at damage before them).
  void metadata_from_index() {
    const auto b = bytes();
    for (const MetadataIndexInfo& mi : metadata_indexes) {
      if (metadata_map.count(mi.offset) != 0) continue;
      const uint64_t size = b.size();
      bool ok = mi.offset >= wire::kMagicSize && mi.offset <= size && mi.length >= wire::kRecordPrefix &&
                mi.length <= size - mi.offset;
      MetadataRecord m;
      if (ok) {
        wire::In h(b.subspan(mi.offset, wire::kRecordPrefix));
        uint8_t op = 0;
        uint64_t len = 0;
        ok = h.u8(op) && h.u64(len) && op == wire::kMetadata && len == mi.length - wire::kRecordPrefix &&
             parse_metadata(b.subspan(mi.offset + wire::kRecordPrefix, len), m);
      }
      if (ok) {
        metadata_map.emplace(mi.offset, std::move(m));
      } else {
        note("MetadataIndex '" + mi.name + "' does not point at a Metadata record (offset " + offset_str(mi.offset) +
             ")");
      }
    }
  }

  const Stats& stats() const { return have_summary_stats ? summary_stats : scan_stats; }
};

Reader::Reader(ReaderOptions opts) : impl_(std::make_unique<Impl>()) { impl_->opts = opts; }
Reader::~Reader() = default;
Reader::Reader(Reader&&) noexcept = default;
Reader& Reader::operator=(Reader&&) noexcept = default;

namespace {
Status read_whole_file(const std::string& path, std::vector<std::byte>& out) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    const int e = errno;
    return Status(e == ENOENT ? ErrorCode::kNotFound : ErrorCode::kIo,
                  "mcap: cannot open '" + path + "': " + std::strerror(e));
  }
  struct stat st{};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    return Status(ErrorCode::kIo, "mcap: '" + path + "' is not a regular file");
  }
  out.resize(static_cast<std::size_t>(st.st_size));
  std::size_t done = 0;
  while (done < out.size()) {
    const ssize_t n = ::read(fd, out.data() + done, out.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      const int e = errno;
      ::close(fd);
      return Status(ErrorCode::kIo, "mcap: read of '" + path + "' failed: " + std::strerror(e));
    }
    if (n == 0) break;  // file shrank while reading: treat what we have as the file
    done += static_cast<std::size_t>(n);
  }
  out.resize(done);
  ::close(fd);
  return Status::ok();
}
}  // namespace

Status Reader::open(const std::string& path) {
  const ReaderOptions opts = impl_ ? impl_->opts : ReaderOptions{};
  try {
    impl_ = std::make_unique<Impl>();
    impl_->opts = opts;
    if (Status s = read_whole_file(path, impl_->file); !s) return s;
    return impl_->load();
  } catch (const std::bad_alloc&) {
    return Status(ErrorCode::kCapacity, "mcap: out of memory reading '" + path + "'");
  } catch (const std::exception& e) {
    return Status(ErrorCode::kInternal, std::string("mcap: ") + e.what());
  }
}

Status Reader::open_memory(std::span<const std::byte> bytes) {
  const ReaderOptions opts = impl_ ? impl_->opts : ReaderOptions{};
  try {
    impl_ = std::make_unique<Impl>();
    impl_->opts = opts;
    impl_->file.assign(bytes.begin(), bytes.end());
    return impl_->load();
  } catch (const std::bad_alloc&) {
    return Status(ErrorCode::kCapacity, "mcap: out of memory");
  } catch (const std::exception& e) {
    return Status(ErrorCode::kInternal, std::string("mcap: ") + e.what());
  }
}

const std::vector<SchemaInfo>& Reader::schemas() const { return impl_->schemas; }
const std::vector<ChannelInfo>& Reader::channels() const { return impl_->channels; }
const std::vector<MetadataRecord>& Reader::metadata() const { return impl_->metadata; }
const RecoveryReport& Reader::recovery() const { return impl_->report; }
const std::string& Reader::profile() const { return impl_->profile; }
const std::string& Reader::library() const { return impl_->library; }

uint64_t Reader::message_count() const { return impl_->stats().message_count; }
uint64_t Reader::message_count(uint16_t channel_id) const {
  const Stats& s = impl_->have_summary_stats && !impl_->summary_stats.per_channel.empty() ? impl_->summary_stats
                                                                                         : impl_->scan_stats;
  const auto it = s.per_channel.find(channel_id);
  return it == s.per_channel.end() ? 0 : it->second;
}
uint64_t Reader::start_time_ns() const { return impl_->stats().start_time; }
uint64_t Reader::end_time_ns() const { return impl_->stats().end_time; }
uint64_t Reader::readable_message_count() const { return impl_->entries.size(); }

bool Reader::next(MessageView& out) {
  Impl& r = *impl_;
  if (!r.last_status || r.cursor >= r.entries.size()) return false;
  const Entry& e = r.entries[r.cursor];
  std::span<const std::byte> base;
  if (e.chunk == kNoChunk) {
    base = r.bytes();
  } else {
    try {
      auto d = r.chunk_data(e.chunk);
      if (!d) {
        r.last_status = d.status();
        return false;
      }
      base = *d;
    } catch (const std::bad_alloc&) {
      r.last_status = Status(ErrorCode::kCapacity, "mcap: out of memory decompressing a chunk");
      return false;
    }
  }
  out.channel_id = e.channel;
  out.sequence = e.sequence;
  out.log_time_ns = e.log_time;
  out.publish_time_ns = e.publish_time;
  out.data = base.subspan(e.data_offset, e.data_length);
  ++r.cursor;
  return true;
}

Status Reader::rewind() {
  impl_->cursor = 0;
  impl_->last_status = Status::ok();
  return Status::ok();
}

const Status& Reader::last_status() const { return impl_->last_status; }

}  // namespace rivermap::mcap

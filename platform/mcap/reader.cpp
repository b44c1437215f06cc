// MCAP reader: see mcap.hpp for what it accepts and how it recovers.
#include <fcntl.h>
#include <lz4frame.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zstd.h>

#include <algorithm>
#include <array>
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
// Bytes read at a time for the CRC of records that are not parsed.
constexpr uint64_t kCrcReadBytes = uint64_t{1} << 20;
// A Chunk record may exceed the uncompressed limit by its header and by
// records that did not compress; this much more is still read.
constexpr uint64_t kChunkHeaderAllowance = uint64_t{1} << 20;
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

// Where the bytes come from: an owned copy (open_memory), or a file read with
// pread through one window buffer, so that a recording of any length costs
// the window, the chunks in use and the message table, never the file's size.
class ByteSource {
 public:
  ByteSource() = default;
  ByteSource(const ByteSource&) = delete;
  ByteSource& operator=(const ByteSource&) = delete;
  ~ByteSource() {
    if (fd_ >= 0) ::close(fd_);
  }

  void set_memory(std::span<const std::byte> bytes) { memory_.assign(bytes.begin(), bytes.end()); }

  Status set_file(const std::string& path, uint64_t window_bytes) {
    fd_ = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd_ < 0) {
      const int e = errno;
      return Status(e == ENOENT ? ErrorCode::kNotFound : ErrorCode::kIo,
                    "mcap: cannot open '" + path + "': " + std::strerror(e));
    }
    struct stat st{};
    if (::fstat(fd_, &st) != 0 || !S_ISREG(st.st_mode)) return Status(ErrorCode::kIo, "mcap: '" + path + "' is not a regular file");
    // The size at open is the file: bytes appended later are not read, and a
    // file that shrinks afterwards gives kIo where the missing bytes are needed.
    size_ = static_cast<uint64_t>(st.st_size);
    window_bytes_ = std::max<uint64_t>(1, window_bytes);
    path_ = path;
    return Status::ok();
  }

  uint64_t size() const { return fd_ >= 0 ? size_ : memory_.size(); }
  bool is_file() const { return fd_ >= 0; }
  // Bytes held for reading (the window's capacity; the copy for memory sources).
  uint64_t buffered_bytes() const { return fd_ >= 0 ? capacity_ : memory_.size(); }

  // Bytes [off, off + n), which the caller keeps within size(). The view
  // stays valid until the next view() call. A file is read from `off` on,
  // at least a window at a time, so that a walk over small records reads
  // each byte once; a view larger than the window grows it to that size.
  Result<std::span<const std::byte>> view(uint64_t off, uint64_t n) {
    if (fd_ < 0) return std::span<const std::byte>(memory_).subspan(static_cast<std::size_t>(off), static_cast<std::size_t>(n));
    if (off >= window_off_ && off - window_off_ <= window_len_ && n <= window_len_ - (off - window_off_))
      return std::span<const std::byte>(window_.get() + (off - window_off_), static_cast<std::size_t>(n));
    const uint64_t want = std::max(n, std::min(window_bytes_, size_ - off));
    if (capacity_ < want) {
      window_len_ = 0;
      window_ = std::make_unique_for_overwrite<std::byte[]>(static_cast<std::size_t>(want));
      capacity_ = want;
    }
    uint64_t done = 0;
    while (done < want) {
      const ssize_t got = ::pread(fd_, window_.get() + done, static_cast<std::size_t>(want - done), static_cast<off_t>(off + done));
      if (got < 0 && errno == EINTR) continue;
      if (got <= 0) {
        window_len_ = 0;
        const std::string why = got < 0 ? std::strerror(errno) : "the file is shorter than at open";
        return Status(ErrorCode::kIo, "mcap: read of '" + path_ + "' at offset " + std::to_string(off + done) + " failed: " + why);
      }
      done += static_cast<uint64_t>(got);
    }
    window_off_ = off;
    window_len_ = want;
    return std::span<const std::byte>(window_.get(), static_cast<std::size_t>(n));
  }

 private:
  std::vector<std::byte> memory_;
  int fd_ = -1;
  uint64_t size_ = 0;
  std::string path_;
  uint64_t window_bytes_ = 1;
  std::unique_ptr<std::byte[]> window_;  // file bytes [window_off_, window_off_ + window_len_)
  uint64_t capacity_ = 0;
  uint64_t window_off_ = 0;
  uint64_t window_len_ = 0;
};

// Decompressed chunks kept for next(): the few a log-time walk alternates
// between where chunks overlap in time, least recently used evicted.
constexpr std::size_t kCacheSlots = 4;
struct CacheSlot {
  int64_t chunk = kNoChunk;
  std::unique_ptr<std::byte[]> data;
  uint64_t capacity = 0;
  uint64_t last_use = 0;
};

}  // namespace

struct Reader::Impl {
  ReaderOptions opts;
  ByteSource src;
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

  std::array<CacheSlot, kCacheSlots> cache;
  uint64_t cache_clock = 0;
  std::unique_ptr<std::byte[]> scratch;  // a chunk decompressed at open but not kept
  uint64_t scratch_capacity = 0;

  ZSTD_DCtx* zctx = nullptr;
  LZ4F_dctx* lctx = nullptr;

  ~Impl() {
    if (zctx != nullptr) ZSTD_freeDCtx(zctx);
    if (lctx != nullptr) LZ4F_freeDecompressionContext(lctx);
  }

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

  // Bytes of chunk `i`'s uncompressed records (read, and decompressed, into
  // the least recently used cache slot if needed).
  Result<std::span<const std::byte>> chunk_data(int64_t i) {
    ChunkSlot& c = chunks[static_cast<std::size_t>(i)];
    if (c.resident) return std::span<const std::byte>(c.resident.get(), c.uncompressed_size);
    // open_memory()'s views stay valid: an uncompressed chunk is read in place.
    if (c.compression == Compression::kNone && !src.is_file()) return src.view(c.records_offset, c.compressed_size);
    CacheSlot* slot = &cache[0];
    for (CacheSlot& s : cache) {
      if (s.chunk == i) {
        s.last_use = ++cache_clock;
        return std::span<const std::byte>(s.data.get(), c.uncompressed_size);
      }
      if (s.last_use < slot->last_use) slot = &s;
    }
    slot->chunk = kNoChunk;
    if (slot->capacity < c.uncompressed_size) {
      slot->data.reset();
      slot->data = std::make_unique_for_overwrite<std::byte[]>(c.uncompressed_size);
      slot->capacity = c.uncompressed_size;
    }
    auto records = src.view(c.records_offset, c.compressed_size);
    if (!records) return records.status();
    if (c.compression == Compression::kNone) {
      if (c.uncompressed_size > 0) std::memcpy(slot->data.get(), records->data(), c.uncompressed_size);
    } else if (Status s = decompress(c.compression, *records, slot->data.get(), c.uncompressed_size); !s) {
      return Status(s.code(), "mcap: chunk " + std::to_string(i) + " failed on re-read: " + s.message());
    }
    slot->chunk = i;
    slot->last_use = ++cache_clock;
    return std::span<const std::byte>(slot->data.get(), c.uncompressed_size);
  }

  // ---- summary ------------------------------------------------------------
  // Returns true when the footer and summary are intact and were loaded.
  // `why` is set when a summary exists but cannot be used. `summary_start`
  // receives the footer's summary_start (0 if none).
  bool load_summary(std::string& why, uint64_t& summary_start_out) {
    const uint64_t size = src.size();
    summary_start_out = 0;
    constexpr std::size_t kFooterRecord = wire::kRecordPrefix + wire::kFooterContent;
    if (size < wire::kMagicSize * 2 + kFooterRecord) return false;
    const uint64_t footer_pos = size - wire::kMagicSize - kFooterRecord;
    auto tail = src.view(footer_pos, kFooterRecord + wire::kMagicSize);
    if (!tail) {
      why = tail.status().message();
      return false;
    }
    if (std::memcmp(tail->data() + kFooterRecord, wire::kMagic, wire::kMagicSize) != 0) return false;
    wire::In f(tail->subspan(0, kFooterRecord));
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
    // The summary through the footer's summary_offset_start field: what the CRC covers.
    const uint64_t crc_end = footer_pos + wire::kRecordPrefix + 16;
    if (crc_end - summary_start > opts.max_chunk_uncompressed_bytes) {
      why = "summary larger than the reader's limit";
      return false;
    }
    auto summary = src.view(summary_start, crc_end - summary_start);
    if (!summary) {
      why = summary.status().message();
      return false;
    }
    if (crc != 0 && crc32(*summary) != crc) {
      why = "summary CRC mismatch";
      return false;
    }
    const uint64_t end = summary_offset_start != 0 ? summary_offset_start : footer_pos;
    wire::In in(summary->subspan(0, static_cast<std::size_t>(end - summary_start)));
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
    // Kept decompressed (or copied, when uncompressed in a file) while the
    // resident budget lasts; past it, checked in the scratch buffer and read
    // again when iterated.
    const bool keep = (slot.compression != Compression::kNone || src.is_file()) &&
                      resident_bytes + usize <= opts.resident_decompressed_budget_bytes;
    std::byte* out = nullptr;
    if (keep) {
      slot.resident = std::make_unique_for_overwrite<std::byte[]>(usize);
      out = slot.resident.get();
    } else if (slot.compression != Compression::kNone) {
      if (scratch_capacity < usize) {
        scratch.reset();
        scratch = std::make_unique_for_overwrite<std::byte[]>(usize);
        scratch_capacity = usize;
      }
      out = scratch.get();
    }
    std::span<const std::byte> data;
    if (slot.compression == Compression::kNone) {
      if (records_len != usize) {
        lose_chunk(record_pos, "uncompressed chunk with records length != uncompressed_size");
        return;
      }
      data = records;
      if (keep && usize > 0) std::memcpy(out, records.data(), usize);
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
      if (Status s = decompress(slot.compression, records, out, usize); !s) {
        lose_chunk(record_pos, s.message());
        return;
      }
      data = std::span<const std::byte>(out, usize);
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
    if (slot.resident) resident_bytes += usize;
    chunks.push_back(std::move(slot));
  }

  void mark_truncated(uint64_t at, const std::string& what) {
    report.truncated = true;
    report.bytes_unreadable = src.size() - at;
    note(what + " at offset " + offset_str(at) + ": file ends early (" + std::to_string(report.bytes_unreadable) +
         " bytes unreadable)");
  }

  // A read that failed where the size at open promised bytes: what follows is
  // unreadable, as if the file ended there.
  void mark_unreadable(uint64_t at, const Status& s) { mark_truncated(at, s.message()); }

  // Walks [pos, limit) record by record. limit == file size means "up to the
  // end of the file" (a record crossing it is truncation); a smaller limit is
  // the summary start (crossing it is corruption). The data-section CRC is
  // computed on the way, over every byte before the DataEnd record, from the
  // views the records are parsed from, so the file is read once.
  void scan(uint64_t limit) {
    const uint64_t size = src.size();
    Crc32 data_crc;
    uint64_t crc_pos = 0;
    // Feeds [crc_pos, upto) to the CRC, reading it for records that are not
    // parsed; false (and the file marked unreadable) on a read failure.
    const auto crc_to = [&](uint64_t upto) {
      while (crc_pos < upto) {
        const uint64_t n = std::min<uint64_t>(upto - crc_pos, kCrcReadBytes);
        auto v = src.view(crc_pos, n);
        if (!v) {
          mark_unreadable(crc_pos, v.status());
          return false;
        }
        data_crc.update(*v);
        crc_pos += n;
      }
      return true;
    };
    uint64_t pos = wire::kMagicSize;
    if (!crc_to(pos)) return;
    bool first = true;
    bool data_end = false;
    while (pos < limit) {
      const uint64_t left = limit - pos;
      if (left < wire::kRecordPrefix) {
        auto op_byte = src.view(pos, 1);
        const bool chunk = op_byte && (*op_byte)[0] == std::byte{wire::kChunk};
        if (limit == size) {
          if (chunk) ++report.chunks_lost;
          mark_truncated(pos, chunk ? "chunk cut short" : "record header cut short");
        } else {
          report.bytes_unreadable += left;
          note("data section: " + std::to_string(left) + " stray bytes before the summary");
        }
        return;
      }
      auto prefix = src.view(pos, wire::kRecordPrefix);
      if (!prefix) {
        mark_unreadable(pos, prefix.status());
        return;
      }
      wire::In h(*prefix);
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
      if (op != wire::kDataEnd) {
        data_crc.update(*prefix);
        crc_pos = content_pos;
      }
      if (first && op != wire::kHeader) note("first record is not a Header");
      // The records whose content is parsed; the others (MessageIndex,
      // Attachment, unknown) are only fed to the CRC.
      const bool parsed = op == wire::kHeader || op == wire::kSchema || op == wire::kChannel || op == wire::kMessage ||
                          op == wire::kChunk || op == wire::kMetadata || op == wire::kDataEnd;
      // A chunk may be its compressed records plus a header past the
      // uncompressed limit; any other record this large is damage.
      const uint64_t max_content = opts.max_chunk_uncompressed_bytes + (op == wire::kChunk ? kChunkHeaderAllowance : 0);
      std::span<const std::byte> content;
      if (parsed && len <= max_content) {
        auto v = src.view(content_pos, len);
        if (!v) {
          mark_unreadable(content_pos, v.status());
          return;
        }
        content = *v;
        if (op != wire::kDataEnd) {
          data_crc.update(content);
          crc_pos = content_pos + len;
        }
      } else if (parsed) {
        if (op == wire::kChunk) {
          lose_chunk(pos, "record of " + std::to_string(len) + " bytes above the reader's limit");
        } else {
          note("record at offset " + offset_str(pos) + " of " + std::to_string(len) +
               " bytes above the reader's limit, skipped");
        }
      }
      const bool have_content = content.size() == len;
      if (op == wire::kDataEnd) {
        wire::In in(content);
        uint32_t crc = 0;
        if (have_content && in.u32(crc) && crc != 0 && data_crc.value() != crc) {
          report.data_crc_mismatch = true;
          note("data section CRC mismatch");
        }
        data_end = true;
      } else if (have_content) {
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
          default:
            break;
        }
      }
      if (op == wire::kFooter) {
        // No DataEnd: a file that skipped it. Check the closing magic.
        auto magic = size - (content_pos + len) < wire::kMagicSize ? Result<std::span<const std::byte>>(Status(ErrorCode::kTruncated, ""))
                                                                   : src.view(content_pos + len, wire::kMagicSize);
        if (!magic || std::memcmp(magic->data(), wire::kMagic, wire::kMagicSize) != 0)
          mark_truncated(content_pos + len, "closing magic");
        return;
      }
      first = false;
      pos = content_pos + len;
      if (data_end) break;
      if (!crc_to(pos)) return;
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
      auto prefix = src.view(pos, wire::kRecordPrefix);
      if (!prefix) {
        mark_unreadable(pos, prefix.status());
        return;
      }
      wire::In h(*prefix);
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
        auto magic = size - pos < wire::kMagicSize ? Result<std::span<const std::byte>>(Status(ErrorCode::kTruncated, ""))
                                                   : src.view(pos, wire::kMagicSize);
        if (!magic || std::memcmp(magic->data(), wire::kMagic, wire::kMagicSize) != 0)
          mark_truncated(pos, "closing magic");
        return;
      }
    }
  }

  Status load() {
    const uint64_t size = src.size();
    auto head = src.view(0, std::min<uint64_t>(size, wire::kMagicSize));
    if (!head) return head.status();
    if (size < wire::kMagicSize) {
      if (size == 0 || std::memcmp(head->data(), wire::kMagic, head->size()) == 0)
        return Status(ErrorCode::kTruncated, "mcap: " + std::to_string(size) + " bytes, shorter than the 8-byte magic");
      return Status(ErrorCode::kCorrupt, "mcap: not an MCAP file (bad magic)");
    }
    if (std::memcmp(head->data(), wire::kMagic, wire::kMagicSize) != 0)
      return Status(ErrorCode::kCorrupt, "mcap: not an MCAP file (bad magic)");

    std::string why;
    uint64_t summary_start = 0;
    report.summary_present = load_summary(why, summary_start);
    if (!why.empty()) note("summary unusable (" + why + "), statistics computed from a linear scan");
    scan(report.summary_present ? summary_start : size);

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
    const uint64_t size = src.size();
    for (const MetadataIndexInfo& mi : metadata_indexes) {
      if (metadata_map.count(mi.offset) != 0) continue;
      bool ok = mi.offset >= wire::kMagicSize && mi.offset <= size && mi.length >= wire::kRecordPrefix &&
                mi.length <= size - mi.offset && mi.length <= opts.max_chunk_uncompressed_bytes;
      MetadataRecord m;
      if (ok) {
        auto record = src.view(mi.offset, mi.length);
        ok = static_cast<bool>(record);
        wire::In h(ok ? record->subspan(0, wire::kRecordPrefix) : std::span<const std::byte>());
        uint8_t op = 0;
        uint64_t len = 0;
        ok = ok && h.u8(op) && h.u64(len) && op == wire::kMetadata && len == mi.length - wire::kRecordPrefix &&
             parse_metadata(record->subspan(wire::kRecordPrefix, len), m);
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

Status Reader::open(const std::string& path) {
  const ReaderOptions opts = impl_ ? impl_->opts : ReaderOptions{};
  try {
    impl_ = std::make_unique<Impl>();
    impl_->opts = opts;
    if (Status s = impl_->src.set_file(path, opts.read_window_bytes); !s) return s;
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
    impl_->src.set_memory(bytes);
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
uint64_t Reader::buffered_bytes() const {
  const Impl& r = *impl_;
  uint64_t n = r.src.buffered_bytes() + r.resident_bytes + r.scratch_capacity + r.entries.capacity() * sizeof(Entry);
  for (const CacheSlot& s : r.cache) n += s.capacity;
  return n;
}

bool Reader::next(MessageView& out) {
  Impl& r = *impl_;
  if (!r.last_status || r.cursor >= r.entries.size()) return false;
  const Entry& e = r.entries[r.cursor];
  std::span<const std::byte> base;
  uint64_t offset = e.data_offset;
  try {
    auto d = e.chunk == kNoChunk ? r.src.view(e.data_offset, e.data_length) : r.chunk_data(e.chunk);
    if (!d) {
      r.last_status = d.status();
      return false;
    }
    base = *d;
    if (e.chunk == kNoChunk) offset = 0;
  } catch (const std::bad_alloc&) {
    r.last_status = Status(ErrorCode::kCapacity, "mcap: out of memory reading a message");
    return false;
  }
  out.channel_id = e.channel;
  out.sequence = e.sequence;
  out.log_time_ns = e.log_time;
  out.publish_time_ns = e.publish_time;
  out.data = base.subspan(offset, e.data_length);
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

// rivermap::mcap - a self-contained MCAP (format version 0, "\x89MCAP0\r\n")
// writer and reader. Specification of this module:
//
// WHAT THE WRITER PRODUCES
//   <Magic><Header>
//   <Schema>* <Channel>*                 written to the data section, outside
//                                        any chunk, at the moment they are added
//   chunked:   (<Chunk><MessageIndex>*)* one MessageIndex per channel that has
//                                        messages in the chunk, ascending channel id
//   unchunked: <Message>*                written as they arrive
//   <Metadata>*                          written outside any chunk when added
//                                        (the open chunk is closed first), so
//                                        they interleave with the chunks above
//   <DataEnd data_section_crc>           CRC-32 of every byte from file offset 0
//                                        (leading magic included) up to the DataEnd
//   summary:   <Schema>* <Channel>* <Statistics> <ChunkIndex>* <MetadataIndex>*
//                                        (grouped by opcode; MetadataIndex.length is
//                                        the whole Metadata record, prefix included)
//   <SummaryOffset>*                     one per non-empty summary group
//   <Footer summary_start, summary_offset_start, summary_crc><Magic>
//   summary_crc is the CRC-32 of every byte from summary_start through the
//   footer's summary_offset_start field. All CRCs are IEEE CRC-32 (reflected
//   polynomial 0xEDB88320, init and final xor 0xFFFFFFFF), own implementation.
//   Schema ids start at 1 (0 means "no schema"); channel ids also start at 1.
//   Schema and Channel records live outside chunks so that a damaged chunk
//   never takes the channel definitions of later chunks with it.
//
// COMPRESSION
//   Per chunk: "" (none), "zstd" (a zstd frame, level WriterOptions::
//   compression_level, default 1), "lz4" (one LZ4 *frame*, lz4frame format,
//   content size recorded). A chunk is closed once its uncompressed records
//   exceed chunk_size_bytes, on flush() and on close(). Each Chunk record
//   carries the CRC-32 of its uncompressed records. Unchunked files ignore
//   `compression`.
//
// READER AND TRUNCATION/CORRUPTION BEHAVIOUR
//   open() reads the file with pread through a window (read_window_bytes),
//   record by record, and keeps only the message table (48 B per message),
//   the chunks within resident_decompressed_budget_bytes and a few chunk
//   buffers: the memory does not grow with the file. open_memory() keeps a
//   copy of the buffer. The file's size at open() is the file; a read that
//   fails later (the file shrank) is kIo from next(). The leading magic is required
//   (shorter than 8 bytes -> kTruncated, wrong bytes -> kCorrupt). When the
//   trailing magic, Footer and summary are intact (summary CRC checked when
//   non-zero), Schemas, Channels and Statistics come from the summary
//   (recovery().summary_present = true). Message locations always come from a
//   bounded linear scan of the data section: every Chunk is decompressed and
//   its uncompressed_crc checked (when non-zero) at open; a chunk that fails
//   (bad CRC, bad compressed stream, size mismatch, malformed inner records,
//   unknown compression) is skipped and counted in chunks_lost, and scanning
//   continues after it. When the file ends early the scan keeps every record
//   and chunk that is complete up to the cut, a cut chunk counts as lost,
//   truncated = true and bytes_unreadable counts the bytes from the first
//   incomplete record to the end of the file. A summary that is corrupt or
//   cut short is ignored (summary_present = false) and statistics are then
//   computed from the scan. A mismatching DataEnd CRC is reported in
//   data_crc_mismatch/detail but does not drop data (chunks carry their own CRC).
//   A record whose content is larger than max_chunk_uncompressed_bytes (a
//   Chunk: that plus 1 MiB) is not read: a chunk is lost, another record is
//   skipped with a note. A read failure during the scan ends it like a cut.
//   Metadata records are collected by the scan (a cut file keeps every one
//   complete before the cut); with an intact summary, MetadataIndex entries
//   pointing at well-formed Metadata records the scan did not reach are added
//   too. metadata() is in file order; malformed ones are noted in detail.
//   Every length field is checked against the bytes that remain; no input can
//   make the reader read out of bounds, throw, or abort.
//   Messages are delivered in log_time order; equal log_times keep file order.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "platform/core/status.hpp"

namespace rivermap::mcap {

enum class Compression { kNone, kZstd, kLz4 };  // chunk compression strings "", "zstd", "lz4"

// The MCAP compression string for `c` ("", "zstd" or "lz4").
std::string_view compression_name(Compression c);

struct WriterOptions {
  std::string profile = "";        // Header.profile, e.g. "ros2"
  std::string library = "rivermap";
  Compression compression = Compression::kZstd;
  int compression_level = 1;       // zstd level; lz4 uses its frame default (fast) whatever this is
  std::size_t chunk_size_bytes = 1 << 20;  // chunk closed when its uncompressed records exceed this
  bool use_chunks = true;
};

// Not thread-safe; one owner. After the first I/O error every later call
// returns that error.
class Writer {
 public:
  Writer();
  ~Writer();  // closes if still open, ignoring errors only there
  Writer(Writer&&) noexcept;
  Writer& operator=(Writer&&) noexcept;
  Writer(const Writer&) = delete;
  Writer& operator=(const Writer&) = delete;

  // Creates/truncates `path` and writes the magic and the Header record.
  Status open(const std::string& path, const WriterOptions& opts);
  // Schema ids start at 1.
  Result<uint16_t> add_schema(std::string_view name, std::string_view encoding, std::string_view data);
  // Channel ids start at 1. schema_id 0 means "no schema"; otherwise it must
  // have been returned by add_schema.
  Result<uint16_t> add_channel(uint16_t schema_id, std::string_view topic, std::string_view message_encoding,
                               const std::vector<std::pair<std::string, std::string>>& metadata = {});
  Status write(uint16_t channel_id, uint32_t sequence, uint64_t log_time_ns, uint64_t publish_time_ns,
               std::span<const std::byte> data);
  // Writes a Metadata record (closing the open chunk first) and remembers it
  // for the summary's Metadata Index. Entries keep their order; keys should
  // be unique (the MCAP map type), which is not checked.
  Status add_metadata(const std::string& name, const std::vector<std::pair<std::string, std::string>>& entries);
  // Closes the open chunk (if any) and hands everything written so far to the
  // OS, so that a crash afterwards loses nothing before this point.
  Status flush();
  // Flushes the open chunk (with its MessageIndex records), writes DataEnd,
  // the summary, SummaryOffsets, Footer and the closing magic.
  Status close();
  bool is_open() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

struct SchemaInfo {
  uint16_t id = 0;
  std::string name, encoding, data;
};

struct ChannelInfo {
  uint16_t id = 0;
  uint16_t schema_id = 0;
  std::string topic, message_encoding;
  std::vector<std::pair<std::string, std::string>> metadata;
};

struct MetadataRecord {
  std::string name;
  std::vector<std::pair<std::string, std::string>> entries;  // in file order
};

// data stays valid until the next call to next(), rewind(), open*() or the
// Reader's destruction.
struct MessageView {
  uint16_t channel_id = 0;
  uint32_t sequence = 0;
  uint64_t log_time_ns = 0;
  uint64_t publish_time_ns = 0;
  std::span<const std::byte> data;
};

// What was lost while opening. detail is a human-readable account ("" when
// nothing was lost).
struct RecoveryReport {
  bool summary_present = false;    // Footer + summary intact and used
  bool truncated = false;          // the file ends before its closing magic
  bool data_crc_mismatch = false;  // DataEnd CRC present and wrong
  uint64_t bytes_unreadable = 0;   // bytes from the first incomplete record to EOF
  uint64_t chunks_lost = 0;        // corrupt chunks plus a chunk cut by truncation
  std::string detail;
};

struct ReaderOptions {
  // A chunk that claims more uncompressed bytes than this is treated as
  // corrupt (protects against absurd allocations from damaged size fields).
  uint64_t max_chunk_uncompressed_bytes = uint64_t{1} << 30;
  // Decompressed chunks are kept in memory after open up to this total;
  // beyond it they are read and decompressed again when iterated (into one
  // of 4 chunk buffers, least recently used first).
  uint64_t resident_decompressed_budget_bytes = uint64_t{64} << 20;
  // open(): the least a file read asks for (a larger record is read whole).
  uint64_t read_window_bytes = uint64_t{1} << 20;
};

class Reader {
 public:
  explicit Reader(ReaderOptions opts = {});
  ~Reader();
  Reader(Reader&&) noexcept;
  Reader& operator=(Reader&&) noexcept;
  Reader(const Reader&) = delete;
  Reader& operator=(const Reader&) = delete;

  // kNotFound (message names the path) if absent, kIo on read failure,
  // kTruncated/kCorrupt if not even the leading magic is there. Everything
  // else opens, with losses in recovery().
  Status open(const std::string& path);
  // Same as open() on an in-memory buffer (copied; the caller's buffer may go away).
  Status open_memory(std::span<const std::byte> bytes);

  const std::vector<SchemaInfo>& schemas() const;    // ascending id
  const std::vector<ChannelInfo>& channels() const;  // ascending id
  const std::vector<MetadataRecord>& metadata() const;  // file order
  const RecoveryReport& recovery() const;
  const std::string& profile() const;  // from the Header record ("" if none)
  const std::string& library() const;

  // From the Statistics record when the summary is present, else computed
  // from the scan.
  uint64_t message_count() const;
  uint64_t message_count(uint16_t channel_id) const;
  uint64_t start_time_ns() const;
  uint64_t end_time_ns() const;
  // Messages next() will deliver (what survived; may be below message_count()
  // if a chunk was lost while the summary was intact).
  uint64_t readable_message_count() const;
  // Heap bytes the reader holds for data: resident chunks, chunk buffers,
  // the read window (or the open_memory copy) and the message table.
  uint64_t buffered_bytes() const;

  // All readable messages in log_time order (equal times in file order).
  // Returns false at the end or on error; then check last_status().
  bool next(MessageView& out);
  Status rewind();
  const Status& last_status() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace rivermap::mcap

// Write and read throughput of rivermap::mcap, in MB/s of message payload
// (benchmark's bytes_per_second), for none/zstd/lz4 chunk compression and two
// message sizes: a 1081-beam lidar scan (ranges + intensities as float32,
// 8648 bytes) and a 1 MiB camera-like frame. Files go to $TMPDIR (or /tmp).
#include <benchmark/benchmark.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "platform/mcap/mcap.hpp"

namespace {

using rivermap::mcap::Compression;

constexpr std::size_t kScanBytes = 1081 * 4 * 2;
constexpr std::size_t kFrameBytes = std::size_t{1} << 20;
constexpr std::size_t kBytesPerFile = std::size_t{64} << 20;

std::string bench_path(const char* tag) {
  const char* dir = std::getenv("TMPDIR");
  return std::string(dir != nullptr ? dir : "/tmp") + "/rivermap_bench_mcap_" + std::to_string(::getpid()) + "_" +
         tag + ".mcap";
}

// Realistic-ish content: scans are smooth ranges with sensor noise plus
// quantised intensities; frames are smooth shading with noise.
std::vector<std::vector<std::byte>> make_messages(std::size_t size, std::size_t count) {
  std::mt19937 rng(42);
  std::normal_distribution<float> noise(0.0f, 0.01f);
  std::vector<std::vector<std::byte>> out;
  // 256 distinct scans (2.2 MB) so no chunk holds a repeated message; 8 distinct frames.
  const std::size_t distinct = std::min<std::size_t>(count, size == kScanBytes ? 256 : 8);
  for (std::size_t m = 0; m < distinct; ++m) {
    std::vector<std::byte> b(size);
    if (size == kScanBytes) {
      std::vector<float> f(1081 * 2);
      for (std::size_t i = 0; i < 1081; ++i) {
        f[i] = 5.0f + 3.0f * std::sin(static_cast<float>(i + m) * 0.01f) + noise(rng);
        f[1081 + i] = static_cast<float>((i * 7 + m) % 256);
      }
      std::memcpy(b.data(), f.data(), size);
    } else {
      // 1024 x 1024 8-bit frame: smooth shading plus 2 bits of sensor noise.
      for (std::size_t i = 0; i < size; ++i) {
        const float x = static_cast<float>(i % 1024), y = static_cast<float>(i / 1024);
        const float v = 128.0f + 60.0f * std::sin(x / 50.0f + static_cast<float>(m)) * std::cos(y / 40.0f);
        b[i] = std::byte(static_cast<uint8_t>(static_cast<int>(v) + static_cast<int>(rng() & 0x3)));
      }
    }
    out.push_back(std::move(b));
  }
  return out;
}

rivermap::mcap::WriterOptions options(int64_t compression) {
  rivermap::mcap::WriterOptions o;
  o.compression = static_cast<Compression>(compression);
  return o;
}

void write_file(const std::string& path, int64_t compression, const std::vector<std::vector<std::byte>>& msgs,
                std::size_t count) {
  rivermap::mcap::Writer w;
  if (!w.open(path, options(compression))) std::abort();
  auto ch = w.add_channel(0, "/bench", "raw");
  if (!ch) std::abort();
  for (std::size_t i = 0; i < count; ++i) {
    if (!w.write(*ch, static_cast<uint32_t>(i), 1000 + i, 1000 + i, msgs[i % msgs.size()])) std::abort();
  }
  if (!w.close()) std::abort();
}

void BM_Write(benchmark::State& state) {
  const int64_t compression = state.range(0);
  const std::size_t size = static_cast<std::size_t>(state.range(1));
  const std::size_t count = kBytesPerFile / size;
  const auto msgs = make_messages(size, count);
  const std::string path = bench_path("write");
  for (auto _ : state) write_file(path, compression, msgs, count);
  state.SetBytesProcessed(static_cast<int64_t>(state.iterations() * count * size));
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (f != nullptr) {
    std::fseek(f, 0, SEEK_END);
    state.counters["ratio"] = static_cast<double>(count * size) / static_cast<double>(std::ftell(f));
    std::fclose(f);
  }
  std::remove(path.c_str());
}

void BM_Read(benchmark::State& state) {
  const int64_t compression = state.range(0);
  const std::size_t size = static_cast<std::size_t>(state.range(1));
  const std::size_t count = kBytesPerFile / size;
  const std::string path = bench_path("read");
  write_file(path, compression, make_messages(size, count), count);
  for (auto _ : state) {
    rivermap::mcap::Reader r;
    if (!r.open(path)) std::abort();
    rivermap::mcap::MessageView m;
    uint64_t sum = 0;
    std::size_t n = 0;
    while (r.next(m)) {
      sum += static_cast<uint8_t>(m.data[m.data.size() / 2]);
      ++n;
    }
    if (n != count) std::abort();
    benchmark::DoNotOptimize(sum);
  }
  state.SetBytesProcessed(static_cast<int64_t>(state.iterations() * count * size));
  std::remove(path.c_str());
}

void args(benchmark::internal::Benchmark* b) {
  b->ArgNames({"compression", "msg_bytes"});
  for (int c : {0, 1, 2})  // kNone, kZstd, kLz4
    for (int64_t s : {static_cast<int64_t>(kScanBytes), static_cast<int64_t>(kFrameBytes)}) b->Args({c, s});
  b->Unit(benchmark::kMillisecond)->UseRealTime();
}

BENCHMARK(BM_Write)->Apply(args);
BENCHMARK(BM_Read)->Apply(args);

}  // namespace

BENCHMARK_MAIN();

// The byte seam under the Hokuyo driver: a serial device (the UTM-30LX's
// USB CDC-ACM port, or a pty), a TCP socket (the -EW variant, or the
// emulator), or a scripted fake for tests. Every OS error comes back as a
// Status naming the device and the errno text; nothing throws.
#pragma once

#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <mutex>
#include <span>
#include <string>
#include <string_view>

#include "platform/core/status.hpp"

namespace rivermap::drivers::hokuyo {

class Transport {
 public:
  virtual ~Transport() = default;
  virtual Status open() = 0;
  // Reads up to out.size() bytes, waiting at most timeout_ms for the first.
  // 0 bytes = timeout. kUnavailable: the peer closed or the device vanished.
  virtual Result<std::size_t> read(std::span<char> out, int timeout_ms) = 0;
  // Writes all of `bytes` within timeout_ms.
  virtual Status write(std::string_view bytes, int timeout_ms) = 0;
  virtual void close() = 0;
  virtual bool is_open() const = 0;
  virtual const std::string& name() const = 0;
};

// A tty in raw mode (8N1, no flow control, no echo). CDC-ACM ignores the
// baud, but a real RS-232 adapter does not, so it is set anyway.
class SerialTransport final : public Transport {
 public:
  static constexpr std::uint32_t kDefaultBaud = 115200;
  explicit SerialTransport(std::string device, std::uint32_t baud = kDefaultBaud);
  ~SerialTransport() override { close(); }
  Status open() override;
  Result<std::size_t> read(std::span<char> out, int timeout_ms) override;
  Status write(std::string_view bytes, int timeout_ms) override;
  void close() override;
  bool is_open() const override { return fd_ >= 0; }
  const std::string& name() const override { return device_; }

 private:
  std::string device_;
  std::uint32_t baud_;
  int fd_ = -1;
};

// "host:port" (numeric IPv4, e.g. 127.0.0.1:10940), TCP_NODELAY.
class TcpTransport final : public Transport {
 public:
  static constexpr int kDefaultConnectTimeoutMs = 1000;
  explicit TcpTransport(std::string host_port, int connect_timeout_ms = kDefaultConnectTimeoutMs);
  ~TcpTransport() override { close(); }
  Status open() override;
  Result<std::size_t> read(std::span<char> out, int timeout_ms) override;
  Status write(std::string_view bytes, int timeout_ms) override;
  void close() override;
  bool is_open() const override { return fd_ >= 0; }
  const std::string& name() const override { return name_; }

 private:
  std::string name_;
  int connect_timeout_ms_;
  int fd_ = -1;
};

// Scripted transport for tests: reads return queued chunks (a chunk is
// returned whole or split to fit); `on_write` may queue the answer to a
// command. Thread-safe so a test thread can queue while the driver reads.
class FakeTransport final : public Transport {
 public:
  explicit FakeTransport(std::string name = "fake") : name_(std::move(name)) {}
  Status open() override;
  Result<std::size_t> read(std::span<char> out, int timeout_ms) override;
  Status write(std::string_view bytes, int timeout_ms) override;
  void close() override;
  bool is_open() const override;
  const std::string& name() const override { return name_; }

  void queue_read(std::string bytes);
  void queue_disconnect();  // the next read fails with kUnavailable and closes
  void fail_next_open(int count) { std::lock_guard lock(mu_); failing_opens_ = count; }
  std::string written() const;
  int open_count() const { std::lock_guard lock(mu_); return opens_; }
  std::function<void(std::string_view written, FakeTransport& self)> on_write;

 private:
  mutable std::mutex mu_;
  std::string name_;
  std::deque<std::string> chunks_;  // "" = disconnect marker
  std::string written_;
  bool open_ = false;
  int opens_ = 0;
  int failing_opens_ = 0;
};

}  // namespace rivermap::drivers::hokuyo

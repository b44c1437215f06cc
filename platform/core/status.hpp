// Error values for faults that are not programmer errors: bad files, bad
// config, sensor faults. Asserts are reserved for invariants; everything a
// user or a device can cause comes back as a Status and must be looked at.
#pragma once

#include <string>
#include <utility>
#include <variant>

namespace rivermap {

enum class ErrorCode {
  kOk = 0,
  kInvalidArgument,   // caller or operator input out of contract
  kNotFound,          // file, topic, key absent
  kIo,                // OS-level read/write failure
  kCorrupt,           // data present but malformed (bad magic, CRC, CDR)
  kTruncated,         // data ends early
  kUnsupported,       // well-formed but not handled (e.g. unknown compression)
  kConfig,            // configuration rejected
  kCapacity,          // a fixed-size buffer would overflow
  kTimeout,
  kUnavailable,       // device or peer gone
  kInternal,
};

const char* error_code_name(ErrorCode code);

class [[nodiscard]] Status {
 public:
  Status() = default;
  Status(ErrorCode code, std::string message) : code_(code), message_(std::move(message)) {}
  static Status ok() { return Status(); }

  bool is_ok() const { return code_ == ErrorCode::kOk; }
  explicit operator bool() const { return is_ok(); }
  ErrorCode code() const { return code_; }
  const std::string& message() const { return message_; }
  std::string to_string() const;

 private:
  ErrorCode code_ = ErrorCode::kOk;
  std::string message_;
};

// A value or the Status that explains its absence.
template <typename T>
class [[nodiscard]] Result {
 public:
  Result(T value) : v_(std::move(value)) {}             // NOLINT: implicit by design
  Result(Status status) : v_(std::move(status)) {}      // NOLINT: implicit by design

  bool is_ok() const { return std::holds_alternative<T>(v_); }
  explicit operator bool() const { return is_ok(); }
  T& value() & { return std::get<T>(v_); }
  const T& value() const& { return std::get<T>(v_); }
  T&& value() && { return std::get<T>(std::move(v_)); }
  T* operator->() { return &std::get<T>(v_); }
  const T* operator->() const { return &std::get<T>(v_); }
  T& operator*() { return value(); }
  const T& operator*() const { return value(); }
  const Status& status() const {
    static const Status kOkStatus;
    return is_ok() ? kOkStatus : std::get<Status>(v_);
  }

 private:
  std::variant<T, Status> v_;
};

}  // namespace rivermap

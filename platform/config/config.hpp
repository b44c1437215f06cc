// rivermap::config - the one configuration format of the stack.
//
// SPECIFICATION
//
// File format. A config is one YAML document (yaml-cpp 0.7) whose top level
// is a mapping from section names to sections. Each module owns one section,
// a flat mapping from parameter keys to values:
//
//   laser_registration:
//     min_range_m: 0.5
//     max_iterations: 30
//     compression: zstd
//     extrinsic: [0, 0, 0.1, 0, 0, 1.5708]
//
// An empty file, an empty section (`laser_registration:`) and a missing
// section all mean "take every default". A file with more than one YAML
// document, a top level that is not a mapping, a section that is not a
// mapping, a non-scalar key or a key given twice (top level or inside a
// section) is rejected by load_file()/load_string(). The text must be UTF-8
// made of YAML's printable characters (tab, LF, CR allowed; other control
// characters, malformed UTF-8 and a byte order mark after the start are
// rejected with their line:column) and at most kMaxConfigBytes long.
//
// Declaring parameters. Every parameter a module takes is declared as a
// ParamSpec with a key, a type, a unit, a default (YAML text) and an allowed
// range; a module keeps them in a constexpr table:
//
//   static constexpr std::array<config::ParamSpec, 2> kParams{{
//       {.key = "min_range_m", .type = config::ParamType::kDouble, .unit = "m",
//        .default_value = "0.1", .min = 0.05, .max = 30.0,
//        .description = "Points closer than this are dropped"},
//       {.key = "compression", .type = config::ParamType::kEnum, .unit = "",
//        .default_value = "zstd", .choices = "none|zstd|lz4",
//        .description = "Log compression"},
//   }};
//   auto section = cfg.section("laser_registration", kParams);
//
// Value rules (checked by Config::section, applied identically to defaults):
//   kDouble      a plain YAML int or float scalar (decimal, 0x hex, 0o octal,
//                1.5, 1e-3, .5, .inf, .nan). Must lie in [min, max]. NaN and
//                +-inf are rejected unless allow_nonfinite is set (NaN then
//                skips the range check; an infinity must still be in range).
//   kInt         a plain YAML integer scalar that fits int64; a float
//                (even 5.0) is rejected. Must lie in [min, max].
//   kBool        plain true/false (also True/TRUE/False/FALSE). yes/no/on/off
//                are rejected.
//   kString      any scalar, quoted or plain; the text as written.
//   kEnum        a scalar that is one of `choices` ("none|zstd|lz4"),
//                case-sensitive.
//   kDoubleList  a sequence of kDouble elements, each in [min, max], of
//                length in [min_len, max_len]. A 6-DOF transform is
//                min_len = max_len = 6.
//   kStringList  a sequence of scalars of length in [min_len, max_len]; if
//                `choices` is not empty every element must be one of them.
// Quoted scalars ("5") are strings: they are not accepted as numbers or
// booleans. A key written with no value (`min_range_m:`) is an error, not a
// request for the default: leave the key out to get the default.
//
// Errors. Nothing in this API throws; yaml-cpp exceptions are caught and
// converted. Every rejection of user input is a Status with
// ErrorCode::kConfig whose message starts with "<origin>:<line>:<column>: "
// (1-based, from yaml-cpp's Mark; omitted where there is no position) and
// names the full dotted key and what is allowed, e.g. (as Status::to_string):
//
//   config error: mission.yaml:12:3: key 'laser_registration.min_range_m' = -1
//     is outside the allowed range [0.05, 30] m
//   config error: mission.yaml:4:3: unknown key 'laser_registration.min_rnge_m';
//     did you mean 'laser_registration.min_range_m'?
//
// (each on one line). The unit is omitted when it is "" or "1". Errors in the
// values of one section are all reported, one per line, in file order.
// Unknown keys are errors (typo protection) and suggest the nearest declared
// key, or list the declared keys when none is close. A file that cannot be
// opened is kNotFound (absent) or kIo (unreadable), naming the path.
//
// Spec errors. A bad ParamSpec (empty, duplicate or malformed key, min > max,
// numeric type without a unit, empty or duplicate enum choice, default that
// does not parse or is out of range, list bounds on a scalar type, ...) is a
// programmer error: section() and validate_specs() return ErrorCode::kInternal
// with a message "parameter spec '<section>.<key>': <problem>".
//
// Typed access. Section holds the validated values after defaults are
// applied. Asking a Section for an undeclared key, or with the getter of
// another type, is a programmer error: it prints the section, key and types
// to stderr and aborts.
//
// Unclaimed sections. Every call to section() claims that name (whether or
// not validation succeeds). After all modules are configured,
// unclaimed_sections() lists the sections present in the file that nobody
// asked for, and check_unclaimed() turns them into a kConfig error with the
// line of each and a suggestion among the claimed names.
//
// Threading. A Config is cheap to copy; copies share the parsed document and
// the set of claimed sections. All const member functions may be called
// concurrently.
#pragma once

#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "platform/core/status.hpp"

namespace rivermap::config {

// Configs are hand-written files of a few kilobytes; anything larger is
// refused before it reaches the YAML parser.
inline constexpr std::size_t kMaxConfigBytes = 4u << 20;

inline constexpr double kInf = std::numeric_limits<double>::infinity();
inline constexpr std::size_t kUnboundedLength = std::numeric_limits<std::size_t>::max();

enum class ParamType { kDouble, kInt, kBool, kString, kEnum, kDoubleList, kStringList };

// "double", "int", "bool", "string", "enum", "double[]", "string[]".
std::string_view param_type_name(ParamType type);

// One declared parameter. A literal type: declare tables constexpr.
struct ParamSpec {
  std::string_view key = {};            // relative to the section: [A-Za-z0-9_-]+, "min_range_m"
  ParamType type = ParamType::kDouble;
  std::string_view unit = {};           // "m", "rad", "Hz", "ns"; "1" if dimensionless; "" non-numeric
  std::string_view default_value = {};  // YAML text: "0.1", "[0, 0, 0]", "true", "zstd"; "" = empty kString
  double min = -kInf;                   // numeric range, inclusive; for kDoubleList every element
  double max = kInf;
  std::size_t min_len = 0;              // lists only: allowed length, inclusive
  std::size_t max_len = kUnboundedLength;
  std::string_view choices = {};        // kEnum (required) / kStringList (optional): "none|zstd|lz4"
  std::string_view description = {};
  bool allow_nonfinite = false;         // kDouble / kDoubleList: accept .nan / .inf
};

namespace detail {
// One validated value inside a Section (implementation detail).
struct ParamValue {
  std::string key;
  ParamType type = ParamType::kDouble;
  bool from_file = false;
  double d = 0.0;
  std::int64_t i = 0;
  bool b = false;
  std::size_t index = 0;  // kEnum: position in choices
  std::string s;          // kString, kEnum
  std::vector<double> doubles;
  std::vector<std::string> strings;
};
}  // namespace detail

// Validated, typed view of one module's parameters (defaults applied).
class Section {
 public:
  Section() = default;  // no parameters; every getter aborts

  const std::string& name() const { return name_; }

  double get_double(std::string_view key) const;               // kDouble
  std::int64_t get_int(std::string_view key) const;            // kInt
  bool get_bool(std::string_view key) const;                   // kBool
  const std::string& get_string(std::string_view key) const;   // kString or kEnum
  std::size_t get_enum_index(std::string_view key) const;      // kEnum: position in choices
  std::span<const double> get_doubles(std::string_view key) const;       // kDoubleList
  std::span<const std::string> get_strings(std::string_view key) const;  // kStringList

  // True when the file gave the key, false when the default was taken.
  bool is_set(std::string_view key) const;

 private:
  friend class Config;
  const detail::ParamValue& entry(std::string_view key, ParamType type, ParamType alt) const;

  std::string name_;
  std::vector<detail::ParamValue> entries_;  // sorted by key
};

class Config {
 public:
  // Reads and structurally checks a file; `path` is the origin in messages.
  static Result<Config> load_file(const std::string& path);
  static Result<Config> load_string(std::string_view yaml, std::string_view origin = "<string>");
  // No sections: every section takes its defaults.
  static Config empty();

  // Validates section `name` against `specs` (see the rules above) and claims it.
  Result<Section> section(std::string_view name, std::span<const ParamSpec> specs) const;

  // Top-level sections present in the file, in file order.
  std::vector<std::string> sections() const;
  // Sections present in the file that no section() call has claimed, in file order.
  std::vector<std::string> unclaimed_sections() const;
  // ok, or kConfig naming every unclaimed section with its line.
  Status check_unclaimed() const;

  const std::string& origin() const;

  // Checks a spec table on its own (kInternal on the first problem).
  static Status validate_specs(std::string_view section, std::span<const ParamSpec> specs);

  // Human-readable table: key, type, unit, default, range, description.
  static std::string describe(std::string_view section, std::span<const ParamSpec> specs);

  struct Impl;  // yaml-cpp lives only in config.cpp

 private:
  explicit Config(std::shared_ptr<Impl> impl) : impl_(std::move(impl)) {}
  std::shared_ptr<Impl> impl_;
};

}  // namespace rivermap::config

// `rivermap probe` as a library: open one device by URI through its driver,
// collect up to `count` messages (or until the timeout), and report what
// arrived. The CLI (cmd_probe.cpp) prints the report; tests call run_probe.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "platform/core/status.hpp"

namespace rivermap::cli {

struct ProbeOptions {
  int count = 20;             // messages to collect
  double timeout_s = 10.0;    // [s] wall time at most
  std::string out_path;       // also record to this MCAP file when not empty
  bool print_messages = true; // one line per message on stdout
};

struct ProbeReport {
  std::string uri;
  std::string kind;     // "scan", "image", "encoder"
  std::string device;   // what the driver learned (vendor, model, serial, format)
  std::uint64_t messages = 0;
  std::uint64_t first_t_ns = 0, last_t_ns = 0;  // [ns] capture times on the probe's clock
  std::map<std::string, std::uint64_t> errors;  // counts by kind, only the non-zero ones
  std::vector<std::pair<std::string, std::string>> first;  // key -> JSON value of the first message

  double span_s() const { return messages > 1 ? static_cast<double>(last_t_ns - first_t_ns) * 1e-9 : 0.0; }
  double rate_hz() const { return span_s() > 0 ? static_cast<double>(messages - 1) / span_s() : 0.0; }
};

// kInvalidArgument: the URI or its query is malformed (names the part);
// kIo: the --out file cannot be written; any other code: the device cannot
// be opened or is not the device the URI names.
Result<ProbeReport> run_probe(const std::string& uri, const ProbeOptions& options);

}  // namespace rivermap::cli

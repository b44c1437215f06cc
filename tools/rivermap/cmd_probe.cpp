// rivermap probe: open one device through its driver, print what arrives.
// Each kind of device has a small adapter here (probe_*); the drivers do the
// work, so what probe shows is what `rivermap fly` would get.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "tools/rivermap/cli.hpp"
#include "tools/rivermap/probe.hpp"

namespace rivermap::cli {

namespace {

constexpr const char* kProbeHelp = R"(usage: rivermap probe URI [--count N] [--timeout S] [--out FILE.mcap] [--json]

Opens one device through its driver and prints what it receives: one line per
message (time on the probe's clock, size, values), then the rate and the
errors the driver counted. URIs:
  scip+serial:///dev/ttyACM0[?baud=115200&intensity=1]   Hokuyo UTM-30LX, USB/serial
  scip+tcp://127.0.0.1:10940[?intensity=1]               Hokuyo UTM-30LX, Ethernet
  aravis://127.0.0.1 | aravis://DEVICE-ID[?fps=..]        GigE Vision / USB3 Vision camera
  v4l2:///dev/video0[?width=..&height=..&fps=..]          V4L2 camera
  gpiod://gpiochip0?a=17&b=18&index=27[&laser_sync=..&camera_strobe=..&cpr=..]
                                                          sweep encoder and sync lines
options:
  --count N        stop after N messages (default 20)
  --timeout S      give up after S seconds (default 10)
  --out FILE.mcap  also record the messages, on the topics the simulator records
  --json           one JSON object instead: uri, kind, messages, rate_hz,
                   errors (counts by kind), first (a summary of the first message)
Exit 0 when N messages arrived, 1 when fewer did before the timeout, 2 on a
bad command line or URI, 5 when the device cannot be opened or is not the
device the URI names (the message says which).
)";

constexpr int kDefaultCount = 20;
constexpr double kDefaultTimeout_s = 10.0;
constexpr int kMaxCount = 1'000'000;
constexpr double kMaxTimeout_s = 3600.0;

bool parse_positive(const std::string& s, double max, double& out) {
  char* end = nullptr;
  const double v = std::strtod(s.c_str(), &end);
  if (end == s.c_str() || *end != '\0' || !(v > 0) || v > max) return false;
  out = v;
  return true;
}

void print_json(const ProbeReport& r) {
  std::printf("{\"uri\": \"%s\", \"kind\": \"%s\", \"messages\": %llu, \"rate_hz\": %.3f, \"errors\": {",
              json_escape(r.uri).c_str(), json_escape(r.kind).c_str(), static_cast<unsigned long long>(r.messages),
              r.rate_hz());
  bool comma = false;
  for (const auto& [k, n] : r.errors) {
    std::printf("%s\"%s\": %llu", comma ? ", " : "", json_escape(k).c_str(), static_cast<unsigned long long>(n));
    comma = true;
  }
  std::printf("}, \"first\": {");
  comma = false;
  for (const auto& [k, v] : r.first) {
    std::printf("%s\"%s\": %s", comma ? ", " : "", json_escape(k).c_str(), v.c_str());
    comma = true;
  }
  std::printf("}}\n");
}

void print_summary(const ProbeReport& r) {
  std::printf("%s (%s): %llu messages in %.3f s, %.2f Hz\n", r.uri.c_str(), r.kind.c_str(),
              static_cast<unsigned long long>(r.messages), r.span_s(), r.rate_hz());
  if (!r.device.empty()) std::printf("device: %s\n", r.device.c_str());
  if (r.errors.empty()) {
    std::printf("errors: none\n");
  } else {
    std::printf("errors:");
    for (const auto& [k, n] : r.errors) std::printf(" %s %llu", k.c_str(), static_cast<unsigned long long>(n));
    std::printf("\n");
  }
}

}  // namespace

int cmd_probe(const std::vector<std::string>& args) {
  ProbeOptions opt;
  opt.count = kDefaultCount;
  opt.timeout_s = kDefaultTimeout_s;
  bool json = false;
  std::string uri;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    auto value = [&](std::string& out) {
      if (i + 1 >= args.size()) return false;
      out = args[++i];
      return true;
    };
    std::string v;
    if (a == "--help" || a == "-h") {
      std::fputs(kProbeHelp, stdout);
      return kExitOk;
    } else if (a == "--json") {
      json = true;
    } else if (a == "--count") {
      double n = 0;
      if (!value(v) || !parse_positive(v, kMaxCount, n) || n != std::floor(n)) {
        return fail("probe", Status(ErrorCode::kInvalidArgument, "--count wants a whole number in [1, 1000000]"));
      }
      opt.count = static_cast<int>(n);
    } else if (a == "--timeout") {
      if (!value(v) || !parse_positive(v, kMaxTimeout_s, opt.timeout_s)) {
        return fail("probe", Status(ErrorCode::kInvalidArgument, "--timeout wants seconds in (0, 3600]"));
      }
    } else if (a == "--out") {
      if (!value(opt.out_path)) return fail("probe", Status(ErrorCode::kInvalidArgument, "--out wants a file"));
    } else if (!a.empty() && a[0] == '-') {
      return fail("probe", Status(ErrorCode::kInvalidArgument, "unknown option " + a));
    } else if (uri.empty()) {
      uri = a;
    } else {
      return fail("probe", Status(ErrorCode::kInvalidArgument, "one URI only (got '" + uri + "' and '" + a + "')"));
    }
  }
  if (uri.empty()) {
    std::fputs(kProbeHelp, stderr);
    return kExitUsage;
  }
  opt.print_messages = !json;
  Result<ProbeReport> r = run_probe(uri, opt);
  if (!r) {
    std::fprintf(stderr, "rivermap probe: %s\n", r.status().to_string().c_str());
    return r.status().code() == ErrorCode::kInvalidArgument ? kExitUsage
           : r.status().code() == ErrorCode::kIo          ? kExitFailure
                                                           : kExitDevice;
  }
  if (json) {
    print_json(*r);
  } else {
    print_summary(*r);
  }
  return r->messages >= static_cast<std::uint64_t>(opt.count) ? kExitOk : kExitFailure;
}

}  // namespace rivermap::cli

#include "tools/rivermap/device_uri.hpp"

#include <algorithm>
#include <cstdlib>

namespace rivermap::cli {

namespace {
constexpr unsigned long kMaxBaud = 1000000;  // above any UART rate the UTM-30LX takes
}  // namespace

Result<UriParts> split_uri(const std::string& uri) {
  const std::size_t sep = uri.find("://");
  if (sep == std::string::npos || sep == 0) {
    return Status(ErrorCode::kInvalidArgument, "'" + uri + "' is not a URI (scheme://device)");
  }
  UriParts p;
  p.scheme = uri.substr(0, sep);
  std::string rest = uri.substr(sep + 3);
  const std::size_t q = rest.find('?');
  if (q != std::string::npos) {
    std::string query = rest.substr(q + 1);
    rest = rest.substr(0, q);
    std::size_t at = 0;
    while (at <= query.size()) {
      const std::size_t amp = std::min(query.find('&', at), query.size());
      const std::string kv = query.substr(at, amp - at);
      const std::size_t eq = kv.find('=');
      if (kv.empty() || eq == std::string::npos || eq == 0) {
        return Status(ErrorCode::kInvalidArgument, uri + ": query part '" + kv + "' is not key=value");
      }
      p.query.emplace_back(kv.substr(0, eq), kv.substr(eq + 1));
      at = amp + 1;
    }
  }
  p.target = rest;
  return p;
}

Result<ScipDevice> make_scip_device(const std::string& uri, const UriParts& parts,
                                    const drivers::hokuyo::DriverConfig& base) {
  using namespace drivers::hokuyo;
  ScipDevice dev;
  dev.config = base;
  dev.serial = parts.scheme == "scip+serial";
  if (!dev.serial && parts.scheme != "scip+tcp") {
    return Status(ErrorCode::kInvalidArgument, uri + ": a Hokuyo URI is scip+serial://PATH or scip+tcp://HOST:PORT");
  }
  std::uint32_t baud = SerialTransport::kDefaultBaud;
  for (const auto& [k, v] : parts.query) {
    if (k == "baud" && dev.serial) {
      char* end = nullptr;
      const unsigned long b = std::strtoul(v.c_str(), &end, 10);
      if (end == v.c_str() || *end != '\0' || b == 0 || b > kMaxBaud) {
        return Status(ErrorCode::kInvalidArgument, uri + ": baud '" + v + "' is not a baud rate");
      }
      baud = static_cast<std::uint32_t>(b);
    } else if (k == "intensity") {
      if (v != "0" && v != "1") return Status(ErrorCode::kInvalidArgument, uri + ": intensity wants 0 or 1");
      dev.config.intensity = v == "1";
    } else {
      return Status(ErrorCode::kInvalidArgument, uri + ": unknown query key '" + k + "'");
    }
  }
  if (parts.target.empty()) return Status(ErrorCode::kInvalidArgument, uri + ": no device");
  if (dev.serial && parts.target[0] != '/') {
    return Status(ErrorCode::kInvalidArgument, uri + ": the serial device must be a path (scip+serial:///dev/ttyACM0)");
  }
  if (!dev.serial && parts.target.find(':') == std::string::npos) {
    return Status(ErrorCode::kInvalidArgument, uri + ": TCP wants host:port (scip+tcp://127.0.0.1:10940)");
  }
  if (dev.serial) {
    dev.transport = std::make_unique<SerialTransport>(parts.target, baud);
  } else {
    dev.transport = std::make_unique<TcpTransport>(parts.target);
  }
  return dev;
}

}  // namespace rivermap::cli

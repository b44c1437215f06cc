// Device URIs shared by `rivermap probe` and `rivermap fly`:
// scheme://target?key=value&... , and the Hokuyo's transports from them.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "drivers/hokuyo/hokuyo_driver.hpp"
#include "drivers/hokuyo/transport.hpp"
#include "platform/core/status.hpp"

namespace rivermap::cli {

struct UriParts {
  std::string scheme, target;
  std::vector<std::pair<std::string, std::string>> query;
};

// kInvalidArgument naming the part when the URI is malformed.
Result<UriParts> split_uri(const std::string& uri);

// scip+serial:///dev/ttyACM0[?baud=N&intensity=0|1] or
// scip+tcp://host:port[?intensity=0|1]: the transport, and the driver config
// (base with the query applied).
struct ScipDevice {
  std::unique_ptr<drivers::hokuyo::Transport> transport;
  drivers::hokuyo::DriverConfig config;
  bool serial = false;
};
Result<ScipDevice> make_scip_device(const std::string& uri, const UriParts& parts,
                                    const drivers::hokuyo::DriverConfig& base = {});

}  // namespace rivermap::cli

#include "modules/registry.hpp"

#include "modules/laser_registration/laser_registration.hpp"
#include "modules/sensor_watchdog/sensor_watchdog.hpp"

namespace rivermap::modules {

std::vector<std::unique_ptr<runtime::Module>> make_module_graph() {
  std::vector<std::unique_ptr<runtime::Module>> graph;
  graph.push_back(std::make_unique<SensorWatchdog>());
  graph.push_back(std::make_unique<LaserRegistration>());
  return graph;
}

}  // namespace rivermap::modules

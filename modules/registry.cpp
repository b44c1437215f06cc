#include "modules/registry.hpp"

#include "modules/canopy_map/canopy_map.hpp"
#include "modules/laser_registration/laser_registration.hpp"
#include "modules/river_map/river_map.hpp"
#include "modules/river_segmentation/river_segmentation.hpp"
#include "modules/sensor_watchdog/sensor_watchdog.hpp"
#include "modules/state_estimator/state_estimator.hpp"
#include "modules/stereo_vo/stereo_vo.hpp"
#include "modules/velocity_limits/velocity_limits.hpp"

namespace rivermap::modules {

std::vector<std::unique_ptr<runtime::Module>> make_module_graph() {
  std::vector<std::unique_ptr<runtime::Module>> graph;
  graph.push_back(std::make_unique<SensorWatchdog>());
  graph.push_back(std::make_unique<LaserRegistration>());
  graph.push_back(std::make_unique<VelocityLimitsModule>());
  graph.push_back(std::make_unique<RiverSegmentation>());
  graph.push_back(std::make_unique<StereoVo>());
  graph.push_back(std::make_unique<StateEstimator>());
  graph.push_back(std::make_unique<RiverMap>());
  graph.push_back(std::make_unique<CanopyMap>());
  return graph;
}

}  // namespace rivermap::modules

// Mission generation with its threads (the camera renders on its own thread,
// each view split over the worker pool, while the mission loop goes on): a
// short mission, for the tsan preset; the rates and determinism of longer
// ones are in sim_test.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdio>
#include <string>

#include "tools/sim/sim.hpp"

namespace rivermap::sim {
namespace {

TEST(Simulate, EveryCameraPairPublishedWithinTheMissionIsWritten) {
  // 15 Hz for 0.25 s: pairs shot at 0, 66.7, 133.3 and 200 ms are published
  // 40 ms later, all by 0.25 s; the one shot at 266.7 ms is not.
  const std::string path = "/tmp/rivermap_sim_threads_test_" + std::to_string(::getpid()) + "_short.mcap";
  SimReport rep;
  ASSERT_TRUE(simulate(SimOptions{.mission = Mission::kSmoke, .seed = 4, .duration_limit_s = 0.25, .camera_rate_hz = 15.0},
                       path, &rep)
                  .is_ok());
  EXPECT_EQ(rep.camera_frames, 4u);
  std::remove(path.c_str());
}

}  // namespace
}  // namespace rivermap::sim

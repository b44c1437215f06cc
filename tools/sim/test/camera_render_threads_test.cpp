// The renderer's worker threads: a view is bit-identical for one thread and
// two (workers take row blocks as they come; the noise is counter-based),
// which is also what the tsan preset checks for races.
#include <gtest/gtest.h>

#include <cstdint>
#include <vector>

#include "tools/sim/camera_render.hpp"
#include "tools/sim/test/camera_render_fixture.hpp"

namespace rivermap::sim {
namespace {

using render_test::camera_at;
using render_test::Fixture;
using render_test::kSeed;

TEST(CameraRender, BitIdenticalForAnyThreadCount) {
  Fixture fx;
  CameraRenderer r1(fx.world, fx.rig.cam, camera_render_params(kSeed), 1);
  CameraRenderer r2(fx.world, fx.rig.cam, camera_render_params(kSeed), 2);
  std::vector<std::uint8_t> b2(fx.n), m2(fx.n);
  const Eigen::Isometry3d pose = camera_at(fx.world, fx.rig, 60.0);
  r1.render(pose, 12.5, fx.exposure, 42, fx.bayer, fx.mask);
  r2.render(pose, 12.5, fx.exposure, 42, b2, m2);
  EXPECT_TRUE(fx.bayer == b2);
  EXPECT_TRUE(fx.mask == m2);
  EXPECT_EQ(r1.last_mean_dn(), r2.last_mean_dn());
  // A different noise key changes the noise, not the scene.
  r2.render(pose, 12.5, fx.exposure, 43, b2, m2);
  EXPECT_FALSE(fx.bayer == b2);
  EXPECT_TRUE(fx.mask == m2);
}

}  // namespace
}  // namespace rivermap::sim

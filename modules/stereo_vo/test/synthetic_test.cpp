// Known-answer tests of the whole pipeline on rendered pairs of a textured
// box scene (test/synthetic_scene.hpp): pure translation, pure rotation and
// both; the estimate is compared with the true T_t-1<-t.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <vector>

#include "modules/stereo_vo/stereo_odometry.hpp"
#include "modules/stereo_vo/test/synthetic_scene.hpp"

namespace rivermap::vo {
namespace {

constexpr double kDeg = 3.14159265358979 / 180.0;
constexpr std::int64_t kFrame_ns = 200'000'000;  // 5 Hz

struct Case {
  const char* name;
  Rigid world_prev, world_cur;
  double tol_m, tol_rad;
};

class SyntheticPairs : public ::testing::TestWithParam<int> {};

void run_case(const Case& c, bool print = true) {
  const Intrinsics k = test::sim_like_camera(752, 480);
  test::Scene scene;
  StereoOdometry vo;
  Params p;
  p.kalman = false;
  ASSERT_TRUE(vo.configure(p, k.width_px, k.height_px));
  ASSERT_TRUE(vo.set_camera(k));
  scene.render(k, c.world_prev, vo.input_left(), vo.input_right());
  ASSERT_EQ(vo.process(0).status, FrameStatus::kFirstFrame);
  scene.render(k, c.world_cur, vo.input_left(), vo.input_right());
  const FrameResult& r = vo.process(kFrame_ns);
  ASSERT_EQ(r.status, FrameStatus::kOk) << c.name;
  const Rigid truth = c.world_prev.inverse() * c.world_cur;  // prev <- cur
  const double et = (r.raw_prev_cur.t - truth.t).norm();
  const double er = so3_log(r.raw_prev_cur.r * truth.r.transpose()).norm();
  if (print) {
    std::printf("%-12s features %d/%d, matches %d, inliers %d, rms %.3f px: |dt| %.2f mm of %.0f mm, |dR| %.4f deg; "
                "sigma_t (%.2f %.2f %.2f) mm\n",
                c.name, r.features_left, r.features_right, r.matches, r.inliers, r.rms_px, 1e3 * et, 1e3 * truth.t.norm(),
                er / kDeg, 1e3 * std::sqrt(r.covariance(0, 0)), 1e3 * std::sqrt(r.covariance(1, 1)),
                1e3 * std::sqrt(r.covariance(2, 2)));
  }
  EXPECT_LT(et, c.tol_m) << c.name;
  EXPECT_LT(er, c.tol_rad) << c.name;
  EXPECT_GT(r.inliers, 100) << c.name;
  EXPECT_LT(r.rms_px, 0.5) << c.name;
}

TEST(SyntheticPairs, PureTranslation) {
  run_case({"translation", test::camera_pose({0, 0, 0}, 0), test::camera_pose({0.08, -0.03, 0.6}, 0), 0.006, 0.05 * kDeg});
}

TEST(SyntheticPairs, PureRotation) {
  run_case({"rotation", test::camera_pose({0, 0, 0}, 0), test::camera_pose({0, 0, 0}, 4 * kDeg, -2 * kDeg, 1 * kDeg), 0.004,
            0.05 * kDeg});
}

TEST(SyntheticPairs, TranslationAndRotation) {
  run_case({"both", test::camera_pose({0.5, 0.2, -1.0}, 10 * kDeg),
            test::camera_pose({0.6, 0.15, -0.3}, 13 * kDeg, 1.5 * kDeg, -1 * kDeg), 0.008, 0.06 * kDeg});
}

TEST(SyntheticPairs, NoMotionGivesZero) {
  run_case({"static", test::camera_pose({0, 0, 0}, 0), test::camera_pose({0, 0, 0}, 0), 0.001, 0.01 * kDeg});
}

}  // namespace
}  // namespace rivermap::vo

// The detection-confidence model against hand computations (paper eq. 2-6)
// and the structure of Fig. 8.
#include "modules/velocity_limits/detection_confidence.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <set>
#include <string>
#include <vector>

#include "tests/support/alloc_counter.hpp"

namespace rivermap::velocity_limits {
namespace {

constexpr double kFig8Ranges_m[] = {10.0, 20.0, 30.0};
constexpr int kFig8Lengths = 19;  // 0.1 to 1.0 m by 0.05

double fig8_length_m(int j) { return 0.1 + 0.05 * j; }

DetectionModel model_for(double length_m, double range_m) {
  DetectionParams p;
  p.obstacle_length_m = length_m;
  p.max_range_m = range_m;
  Result<DetectionModel> m = DetectionModel::create(p);
  EXPECT_TRUE(m.is_ok()) << m.status().to_string();
  return m.value();
}

TEST(DetectionConfidence, UnseenAngleByHand) {
  // Eq. 2, 40 Hz scans, 1 Hz sweep: sqrt(2) * 2 pi * 1 / 40 = sqrt(2) * pi / 20
  //   = 1.41421356 * 0.15707963 = 0.22214415 rad (12.7 deg).
  EXPECT_NEAR(unseen_angle_rad(40.0, 1.0), 0.22214415, 1e-8);
  EXPECT_NEAR(model_for(0.1, 30.0).unseen_angle_rad(), 0.22214415, 1e-8);
}

TEST(DetectionConfidence, ObstacleAngleByHand) {
  // Eq. 3, l = 0.1 m at r = 10 m: 2 atan(0.005); atan x = x - x^3/3 + ...
  //   = 2 (0.005 - 4.1667e-8) = 0.0099999167 rad.
  EXPECT_NEAR(obstacle_angle_rad(0.1, 10.0), 0.0099999167, 1e-10);
}

TEST(DetectionConfidence, ProbabilityAfterOneAndTwoSweepsByHand) {
  // l = 1 m, D_0 = 10 m, v = 2 m/s, 1 Hz: r_1 = 10 m, r_2 = 10 - 2 = 8 m (eq. 5).
  //   theta_o(10) = 2 atan(0.05)   = 2 (0.05 - 4.1667e-5 + 6.25e-8)   = 0.09991679
  //   theta_o(8)  = 2 atan(0.0625) = 2 (0.0625 - 8.138e-5 + 1.907e-7) = 0.12483762
  //   ratios to theta_u = 0.22214415: 0.449784 and 0.561967 (both < 1)
  //   P_1 = 0.449784
  //   P_2 = 1 - (1 - 0.449784)(1 - 0.561967) = 1 - 0.550216 * 0.438033 = 0.758987
  const DetectionModel m = model_for(1.0, 10.0);
  EXPECT_NEAR(m.detection_probability(1, 2.0), 0.449784, 1e-6);
  EXPECT_NEAR(m.detection_probability(2, 2.0), 0.758987, 1e-6);
  EXPECT_EQ(m.detection_probability(0, 2.0), 0.0);
  // A close obstacle fills the gap: theta_o(1 m) = 2 atan(0.5) = 0.927 > theta_u.
  EXPECT_EQ(m.detection_probability(1, 2.0, 1.0), 1.0);
}

TEST(DetectionConfidence, SweepsToConfidenceIsTheFirstKReachingIt) {
  // l = 1 m, D_0 = 30 m, v = 3.03 m/s: r_i = 30 - 3.03 (i - 1); by eq. 4
  // P_8 = 0.92881 < 0.95 <= P_9 = 0.98431, so k = 9.
  const DetectionModel m = model_for(1.0, 30.0);
  EXPECT_EQ(m.sweeps_to_confidence(3.03), 9);
  EXPECT_LT(m.detection_probability(8, 3.03), 0.95);
  EXPECT_GE(m.detection_probability(9, 3.03), 0.95);
  EXPECT_NEAR(m.detection_probability(8, 3.03), 0.928807, 1e-5);
  EXPECT_NEAR(m.detection_probability(9, 3.03), 0.984307, 1e-5);
  // And in general P_{k-1} < p <= P_k.
  for (double v = 0.1; v < 5.0; v += 0.37) {
    const int k = m.sweeps_to_confidence(v);
    ASSERT_GT(k, 0) << v;
    EXPECT_GE(m.detection_probability(k, v), 0.95) << v;
    EXPECT_LT(m.detection_probability(k - 1, v), 0.95) << v;
  }
}

TEST(DetectionConfidence, NoKWhenTheVehicleReachesTheObstacleFirst) {
  // l = 0.1 m, D_0 = 10 m, v = 20 m/s: r_1 = 10 m (P_1 = 0.045), r_2 = -10 m.
  const DetectionModel m = model_for(0.1, 10.0);
  EXPECT_EQ(m.sweeps_to_confidence(20.0), 0);
  EXPECT_FALSE(m.is_safe(20.0));
  EXPECT_NEAR(m.detection_probability(5, 20.0), m.detection_probability(1, 20.0), 1e-15);
  EXPECT_EQ(m.sweeps_to_confidence(0.0), 0);
  EXPECT_EQ(m.sweeps_to_confidence(1.0, 0.0), 0);
}

TEST(DetectionConfidence, SafeVelocityByHandEq6AsPrinted) {
  // l = 0.5 m, D_0 = 10 m: D_0 - L_C = 9.5 m.
  //   v = 1.48: k = 6 (P_5 = 0.8962 < 0.95 <= P_6 = 0.9858)
  //     (6/1 + 0.1) 1.48 + 1.48^2 / 5 = 9.028 + 0.43808 = 9.46608 <= 9.5: safe
  //   v = 1.49: k = 6 (P_5 = 0.8981, P_6 = 0.9878)
  //     (6/1 + 0.1) 1.49 + 1.49^2 / 5 = 9.089 + 0.44402 = 9.53302 >  9.5: not safe
  // (With v^2 / (2a) 1.49 would pass: 9.089 + 0.222 = 9.311; the printed form is used.)
  const DetectionModel a = model_for(0.5, 10.0);
  EXPECT_EQ(a.sweeps_to_confidence(1.48), 6);
  EXPECT_EQ(a.sweeps_to_confidence(1.49), 6);
  EXPECT_TRUE(a.is_safe(1.48));
  EXPECT_FALSE(a.is_safe(1.49));
  const SafeVelocity sa = a.safe_velocity();
  EXPECT_NEAR(sa.velocity_m_s, 1.48, 1e-9);
  EXPECT_EQ(sa.sweeps, 6);

  // l = 1 m, D_0 = 30 m: D_0 - L_C = 29.5 m; k = 9 at both (see above).
  //   v = 3.03: 9.1 * 3.03 + 3.03^2 / 5 = 27.573 + 1.83618 = 29.40918 <= 29.5: safe
  //   v = 3.04: 9.1 * 3.04 + 3.04^2 / 5 = 27.664 + 1.84832 = 29.51232 >  29.5: not safe
  const DetectionModel b = model_for(1.0, 30.0);
  EXPECT_EQ(b.sweeps_to_confidence(3.04), 9);
  EXPECT_TRUE(b.is_safe(3.03));
  EXPECT_FALSE(b.is_safe(3.04));
  const SafeVelocity sb = b.safe_velocity();
  EXPECT_NEAR(sb.velocity_m_s, 3.03, 1e-9);
  EXPECT_EQ(sb.sweeps, 9);
}

TEST(DetectionConfidence, DistanceFormIsMaxRangeForm) {
  // The online form at distance d is the Fig. 8 form with D_0 = d.
  const DetectionModel far = model_for(0.5, 30.0);
  const DetectionModel near = model_for(0.5, 10.0);
  EXPECT_EQ(far.safe_velocity(10.0).velocity_m_s, near.safe_velocity().velocity_m_s);
  EXPECT_EQ(far.sweeps_to_confidence(1.2, 10.0), near.sweeps_to_confidence(1.2));
  EXPECT_EQ(far.detection_probability(3, 1.2, 10.0), near.detection_probability(3, 1.2));
  // Too close to stop in the C-space margin: nothing is safe.
  EXPECT_EQ(far.safe_velocity(0.4).velocity_m_s, 0.0);
  EXPECT_EQ(far.safe_velocity(0.4).sweeps, 0);
}

TEST(DetectionConfidence, MonotoneInLengthAndRangeOverTheFig8Grid) {
  std::vector<std::vector<double>> v(std::size(kFig8Ranges_m));
  for (std::size_t r = 0; r < std::size(kFig8Ranges_m); ++r) {
    for (int j = 0; j < kFig8Lengths; ++j) {
      v[r].push_back(model_for(fig8_length_m(j), kFig8Ranges_m[r]).safe_velocity().velocity_m_s);
      EXPECT_GT(v[r].back(), 0.0);
      if (j > 0) { EXPECT_GE(v[r][j], v[r][j - 1]) << "range " << kFig8Ranges_m[r] << " length " << fig8_length_m(j); }
      if (r > 0) { EXPECT_GE(v[r][j], v[r - 1][j]) << "range " << kFig8Ranges_m[r] << " length " << fig8_length_m(j); }
    }
  }
  // Longer obstacles and longer range strictly help somewhere (not a flat model).
  EXPECT_GT(v[2].back(), v[2].front());
  EXPECT_GT(v[2].front(), v[0].front());
}

TEST(DetectionConfidence, SafeVelocityStepsWithK) {
  for (const double range_m : kFig8Ranges_m) {
    std::set<int> ks;
    SafeVelocity prev;
    for (int j = 0; j < kFig8Lengths; ++j) {
      const SafeVelocity s = model_for(fig8_length_m(j), range_m).safe_velocity();
      ks.insert(s.sweeps);
      if (j > 0) {
        EXPECT_LE(s.sweeps, prev.sweeps) << "range " << range_m << " length " << fig8_length_m(j);
        // The velocity is set by k through eq. 6: same k, same velocity;
        // a smaller k, a jump up.
        if (s.sweeps == prev.sweeps) {
          EXPECT_EQ(s.velocity_m_s, prev.velocity_m_s) << "range " << range_m << " length " << fig8_length_m(j);
        } else {
          EXPECT_GT(s.velocity_m_s, prev.velocity_m_s + kVelocityStep_m_s / 2)
              << "range " << range_m << " length " << fig8_length_m(j);
        }
      }
      prev = s;
    }
    EXPECT_GE(ks.size(), 2u) << range_m;
    if (range_m == 30.0) { EXPECT_GE(ks.size(), 10u); }  // 56 sweeps at 0.1 m down to 9 at 1 m
  }
}

TEST(DetectionConfidence, ValidationNamesTheBadField) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const struct {
    const char* field;
    double DetectionParams::*member;
  } fields[] = {
      {"obstacle_length_m", &DetectionParams::obstacle_length_m}, {"max_range_m", &DetectionParams::max_range_m},
      {"cspace_m", &DetectionParams::cspace_m},                   {"reaction_s", &DetectionParams::reaction_s},
      {"accel_m_s2", &DetectionParams::accel_m_s2},               {"scan_rate_hz", &DetectionParams::scan_rate_hz},
      {"sweep_rate_hz", &DetectionParams::sweep_rate_hz},         {"confidence", &DetectionParams::confidence},
  };
  EXPECT_TRUE(validate(DetectionParams{}).is_ok());
  for (const auto& f : fields) {
    for (const double bad : {0.0, -1.0, nan, std::numeric_limits<double>::infinity()}) {
      DetectionParams p;
      p.*f.member = bad;
      const Status st = validate(p);
      ASSERT_FALSE(st.is_ok()) << f.field << " = " << bad;
      EXPECT_EQ(st.code(), ErrorCode::kInvalidArgument);
      EXPECT_NE(st.message().find(f.field), std::string::npos) << st.message();
      EXPECT_FALSE(DetectionModel::create(p).is_ok()) << f.field;
    }
  }
  for (const double bad : {1.0, 1.5}) {
    DetectionParams p;
    p.confidence = bad;
    const Status st = validate(p);
    ASSERT_FALSE(st.is_ok()) << bad;
    EXPECT_NE(st.message().find("confidence"), std::string::npos) << st.message();
  }
  // The table checks its own step and the params.
  const Result<SafeVelocityTable> no_step = SafeVelocityTable::build(DetectionParams{}, 0.0);
  ASSERT_FALSE(no_step.is_ok());
  EXPECT_NE(no_step.status().message().find("range_step_m"), std::string::npos);
  DetectionParams bad_len;
  bad_len.obstacle_length_m = -0.1;
  const Result<SafeVelocityTable> bad_params = SafeVelocityTable::build(bad_len, 0.5);
  ASSERT_FALSE(bad_params.is_ok());
  EXPECT_NE(bad_params.status().message().find("obstacle_length_m"), std::string::npos);
  EXPECT_FALSE(SafeVelocityTable::build(DetectionParams{}, 1e-6).is_ok()) << "too many entries";
}

TEST(SafeVelocityTable, AgreesWithTheDirectComputation) {
  DetectionParams p;
  p.obstacle_length_m = 0.5;
  p.max_range_m = 30.0;
  const DetectionModel m = DetectionModel::create(p).value();
  Result<SafeVelocityTable> built = SafeVelocityTable::build(p, 0.25);
  ASSERT_TRUE(built.is_ok()) << built.status().to_string();
  const SafeVelocityTable& t = built.value();
  ASSERT_EQ(t.size(), 121u);  // 0, 0.25, ..., 29.75, 30
  EXPECT_EQ(t.range_at_m(0), 0.0);
  EXPECT_EQ(t.range_at_m(120), 30.0);
  for (std::size_t i = 0; i < t.size(); ++i) {
    const double r_m = t.range_at_m(i);
    const double direct = m.safe_velocity(r_m).velocity_m_s;
    EXPECT_EQ(t.at(i), direct) << r_m;
    EXPECT_EQ(t.lookup_m_s(r_m), direct) << r_m;
    // Between grid points: the entry below.
    if (i + 1 < t.size()) { EXPECT_EQ(t.lookup_m_s(r_m + 0.1), direct) << r_m + 0.1; }
  }
  EXPECT_EQ(t.lookup_m_s(30.0), m.safe_velocity().velocity_m_s);
  EXPECT_EQ(t.lookup_m_s(80.0), m.safe_velocity().velocity_m_s);
  EXPECT_EQ(t.lookup_m_s(0.0), 0.0);
  EXPECT_EQ(t.lookup_m_s(-3.0), 0.0);
  EXPECT_EQ(t.lookup_m_s(std::numeric_limits<double>::quiet_NaN()), 0.0);

  // A max range off the step grid keeps max_range_m as the last entry.
  p.max_range_m = 10.3;
  const SafeVelocityTable odd = SafeVelocityTable::build(p, 0.5).value();
  ASSERT_EQ(odd.size(), 22u);  // 0 .. 10.0, then 10.3
  EXPECT_EQ(odd.range_at_m(20), 10.0);
  EXPECT_EQ(odd.lookup_m_s(10.2), odd.at(20));
  EXPECT_EQ(odd.lookup_m_s(10.3), DetectionModel::create(p).value().safe_velocity().velocity_m_s);
}

TEST(SafeVelocityTable, LookupAndModelDoNotAllocate) {
  const DetectionModel m = model_for(0.3, 20.0);
  const SafeVelocityTable t = SafeVelocityTable::build(m.params(), 0.1).value();
  double sum = 0.0;
  test::AllocationScope scope;
  for (int i = 0; i < 1000; ++i) sum += t.lookup_m_s(0.037 * i);
  sum += m.safe_velocity(12.0).velocity_m_s + m.detection_probability(4, 1.0) + m.sweeps_to_confidence(1.0);
  EXPECT_EQ(scope.allocations(), 0u);
  EXPECT_GT(sum, 0.0);
}

}  // namespace
}  // namespace rivermap::velocity_limits

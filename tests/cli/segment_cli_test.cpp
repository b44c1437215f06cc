// `rivermap segment` end to end on synthetic river scenes the test draws with
// OpenCV, with a known answer: smooth sky and textured trees above a known
// horizon row; below it a smooth, muddy, rippled river (a trapezoid narrowing
// towards the horizon, moving a little from frame to frame) between textured
// banks that look like the trees. The masks must be binary at the input's
// size, and the error must beat "everything below the horizon is river" by a
// wide margin; bad inputs give the CLI's exit codes.
#include <gtest/gtest.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <numbers>
#include <sstream>
#include <string>
#include <vector>

#include "tests/cli/cli_support.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap {
namespace {

using test::CliRun;

constexpr int kWidth = 640, kHeight = 480;
constexpr int kHorizonRow = 200;   // [px] first row of the water plane
constexpr int kTreeTop = 40;       // [px] trees between here and the horizon (a forested valley)
constexpr int kFrames = 4;
// The banks are ~37 % of the image: the baseline's whole error. The method
// measured 4.0 % mean (0.4-7.6 % per frame: in some frames the GMMs take bank
// patches, which look like the trees, as confident river examples); the bounds
// leave room for that and still demand most of the bank be rejected.
constexpr double kMaxMeanErrorPct = 10.0;
constexpr double kMaxFractionOfBaseline = 0.3;

std::string tmpdir() {
  static const std::string dir = test::temp_dir("segment_cli_test");
  return dir;
}

// 'path' for the shell (built piecewise: GCC 12's -Wrestrict misfires on "'" + s at -O3).
std::string shell_quoted(const std::string& path) {
  std::string q(1, '\'');
  q.append(path).push_back('\'');
  return q;
}

CliRun segment(const std::string& args) { return test::run_command(RIVERMAP_CLI_PATH " segment " + args); }

// Band-limited noise: normal noise of sigma, blurred over k px.
cv::Mat texture(cv::RNG& rng, int h, int w, double sigma, int k) {
  cv::Mat n(h, w, CV_32FC3);
  rng.fill(n, cv::RNG::NORMAL, cv::Scalar::all(0), cv::Scalar::all(sigma));
  if (k > 1) cv::blur(n, n, cv::Size(k, k));
  return n;
}

// The river: bottom edge from x0 to x1, narrowing to [t0, t1] at the horizon.
std::vector<cv::Point> river_polygon(int frame) {
  const int shift = 20 * frame;
  return {{120 + shift, kHeight - 1}, {520 + shift / 2, kHeight - 1}, {350 + shift / 3, kHorizonRow}, {280 + shift / 3, kHorizonRow}};
}

struct Scene {
  cv::Mat bgr, mask;  // mask: 255 river
};

Scene draw_scene(int frame) {
  cv::RNG rng(static_cast<std::uint64_t>(1000 + frame));
  cv::Mat img(kHeight, kWidth, CV_32FC3);
  // Sky: bright blue, a vertical gradient, nearly flat.
  for (int v = 0; v < kHeight; ++v) {
    img.row(v).setTo(cv::Scalar(235 - 0.2 * v, 200 - 0.15 * v, 150 - 0.1 * v));
  }
  img += texture(rng, kHeight, kWidth, 2.0, 1);
  // Trees and banks: green-brown, strongly textured.
  const cv::Mat foliage = texture(rng, kHeight, kWidth, 60.0, 3) + cv::Scalar(50, 110, 70);
  foliage.rowRange(kTreeTop, kHeight).copyTo(img.rowRange(kTreeTop, kHeight));
  // Water: muddy brown (a hue nowhere above the horizon), smooth, faint horizontal ripples.
  cv::Mat water(kHeight, kWidth, CV_32FC3);
  for (int v = 0; v < kHeight; ++v) {
    const double ripple = 4.0 * std::sin(v * 0.9 + frame);
    water.row(v).setTo(cv::Scalar(60 + ripple, 95 + ripple, 125 + ripple));
  }
  water += texture(rng, kHeight, kWidth, 3.0, 1);
  Scene s;
  s.mask = cv::Mat::zeros(kHeight, kWidth, CV_8U);
  const std::vector<std::vector<cv::Point>> poly{river_polygon(frame)};
  cv::fillPoly(s.mask, poly, cv::Scalar(255));
  s.mask.rowRange(0, kHorizonRow).setTo(0);  // the polygon's top edge sits on the horizon
  water.copyTo(img, s.mask);
  img.convertTo(s.bgr, CV_8UC3);
  return s;
}

struct Fixture {
  std::string images, gt;
};

const Fixture& scenes() {
  static const Fixture f = [] {
    Fixture x{tmpdir() + "/images", tmpdir() + "/gt"};
    EXPECT_EQ(std::system(("mkdir -p " + shell_quoted(x.images) + " " + shell_quoted(x.gt)).c_str()), 0);
    for (int i = 0; i < kFrames; ++i) {
      const Scene s = draw_scene(i);
      const std::string stem = "frame_00" + std::to_string(i);
      EXPECT_TRUE(cv::imwrite(x.images + "/" + stem + ".png", s.bgr));
      // Both GT namings are accepted; the last frame has none.
      if (i + 1 < kFrames) {
        EXPECT_TRUE(cv::imwrite(x.gt + "/" + stem + (i % 2 == 0 ? ".png" : "_mask.png"), s.mask));
      }
    }
    std::ofstream(x.images + "/README.txt") << "not an image\n";
    return x;
  }();
  return f;
}

// The CSV row of `image` as fields.
std::vector<std::string> csv_row(const std::string& path, const std::string& image) {
  std::ifstream in(path);
  for (std::string line; std::getline(in, line);) {
    std::vector<std::string> f;
    std::stringstream ss(line);
    for (std::string cell; std::getline(ss, cell, ',');) f.push_back(cell);
    if (!f.empty() && (f[0] == image || f[0] == "\"" + image + "\"")) return f;
  }
  return {};
}

TEST(SegmentCli, MasksAreBinaryAtTheInputSizeAndBeatTheHorizonBaseline) {
  const Fixture& f = scenes();
  const std::string out = tmpdir() + "/out";
  const CliRun r = segment(shell_quoted(f.images) + " --out " + shell_quoted(out) + " --horizon 200 --gt " + shell_quoted(f.gt));
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("skipping README.txt"), std::string::npos) << r.out;
  for (int i = 0; i < kFrames; ++i) {
    const std::string stem = "frame_00" + std::to_string(i);
    EXPECT_NE(r.out.find(stem), std::string::npos) << r.out;
    const cv::Mat m = cv::imread(out + "/" + stem + "_mask.png", cv::IMREAD_UNCHANGED);
    ASSERT_FALSE(m.empty()) << stem;
    EXPECT_EQ(m.type(), CV_8UC1);
    EXPECT_EQ(m.cols, kWidth);
    EXPECT_EQ(m.rows, kHeight);
    EXPECT_EQ(cv::countNonZero((m != 0) & (m != 255)), 0) << stem << ": values other than 0 / 255";
    EXPECT_GT(cv::countNonZero(m), 0) << stem << ": no river found";
    EXPECT_EQ(cv::countNonZero(m.rowRange(0, kHorizonRow)), 0) << stem << ": river above the horizon";
    const cv::Mat ov = cv::imread(out + "/" + stem + "_overlay.png", cv::IMREAD_COLOR);
    EXPECT_EQ(ov.cols, kWidth);
    EXPECT_EQ(ov.rows, kHeight);
  }
  // The frame without ground truth is noted and left out of the mean.
  EXPECT_NE(r.out.find("no ground-truth mask"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("mean of 3 of 4 images"), std::string::npos) << r.out;
  const std::vector<std::string> mean = csv_row(out + "/errors.csv", "mean");
  ASSERT_GE(mean.size(), 3u) << r.out;
  const double err = std::strtod(mean[1].c_str(), nullptr), base = std::strtod(mean[2].c_str(), nullptr);
  std::printf("mean error %.2f %% vs baseline %.2f %%\n", err, base);
  EXPECT_LT(err, kMaxMeanErrorPct) << r.out;
  EXPECT_LT(err, kMaxFractionOfBaseline * base) << r.out;
  for (int i = 0; i + 1 < kFrames; ++i) {
    const std::vector<std::string> row = csv_row(out + "/errors.csv", "frame_00" + std::to_string(i));
    ASSERT_GE(row.size(), 3u) << i;
    EXPECT_LT(std::strtod(row[1].c_str(), nullptr), std::strtod(row[2].c_str(), nullptr)) << r.out;
  }
}

TEST(SegmentCli, AttitudeGivesTheSameHorizonAsTheRow) {
  const Fixture& f = scenes();
  // Level camera (no mount pitch) tilted so that the horizon is at row 200:
  // pitch = atan((200 - cy) / fy), fy of the default 97 deg HFOV at 640 px.
  const double fx = 0.5 * kWidth / std::tan(0.5 * 97.0 * std::numbers::pi / 180.0);
  const double pitch = std::atan((kHorizonRow - (0.5 * kHeight - 0.5)) / fx);
  const std::string att = tmpdir() + "/attitude.csv";
  {
    std::ofstream a(att);
    a << "stem,roll_rad,pitch_rad\n";
    for (int i = 0; i < kFrames; ++i) a << "frame_00" << i << ",0," << pitch << "\n";
  }
  const std::string out = tmpdir() + "/out_att";
  const CliRun r = segment(shell_quoted(f.images) + " --out " + shell_quoted(out) + " --mount-pitch 0 --attitude " + shell_quoted(att));
  ASSERT_EQ(r.code, 0) << r.out;
  const std::vector<std::string> row = csv_row(out + "/errors.csv", "frame_000");
  ASSERT_GE(row.size(), 4u) << r.out;
  EXPECT_NEAR(std::strtod(row[3].c_str(), nullptr), kHorizonRow, 0.1) << r.out;
  // A missing attitude line names the image.
  std::ofstream(att) << "frame_000,0,0\n";
  const CliRun m = segment(shell_quoted(f.images) + " --out " + shell_quoted(out) + " --attitude " + shell_quoted(att));
  EXPECT_EQ(m.code, cli::kExitInput) << m.out;
  EXPECT_NE(m.out.find("frame_001"), std::string::npos) << m.out;
}

TEST(SegmentCli, HorizonOutsideTheImageIsNoted) {
  const Fixture& f = scenes();
  const std::string out = tmpdir() + "/out_sky";
  const CliRun sky = segment(shell_quoted(f.images) + " --out " + shell_quoted(out) + " --horizon 600");
  ASSERT_EQ(sky.code, 0) << sky.out;
  EXPECT_NE(sky.out.find("horizon below the image"), std::string::npos) << sky.out;
  const cv::Mat m = cv::imread(out + "/frame_000_mask.png", cv::IMREAD_UNCHANGED);
  ASSERT_FALSE(m.empty());
  EXPECT_EQ(cv::countNonZero(m), 0);
  const CliRun water = segment(shell_quoted(f.images) + " --out " + shell_quoted(out + "_w") + " --horizon -50");
  ASSERT_EQ(water.code, 0) << water.out;
  EXPECT_NE(water.out.find("horizon above the image"), std::string::npos) << water.out;
}

TEST(SegmentCli, OtherSizesAndJpegComeBackAtTheInputSize) {
  constexpr int kOtherWidth = 800, kOtherHeight = 450;  // 16:9, resized anisotropically to 640x480
  const std::string dir = tmpdir() + "/sizes";
  ASSERT_EQ(std::system(("mkdir -p " + shell_quoted(dir)).c_str()), 0);
  cv::Mat big;
  cv::resize(draw_scene(0).bgr, big, cv::Size(kOtherWidth, kOtherHeight), 0, 0, cv::INTER_LINEAR);
  ASSERT_TRUE(cv::imwrite(dir + "/wide.jpg", big));
  const std::string out = tmpdir() + "/out_sizes";
  const int row = kHorizonRow * kOtherHeight / kHeight;
  const CliRun r = segment(shell_quoted(dir) + " --out " + shell_quoted(out) + " --horizon " + std::to_string(row));
  ASSERT_EQ(r.code, 0) << r.out;
  const cv::Mat m = cv::imread(out + "/wide_mask.png", cv::IMREAD_UNCHANGED);
  ASSERT_FALSE(m.empty()) << r.out;
  EXPECT_EQ(m.cols, kOtherWidth);
  EXPECT_EQ(m.rows, kOtherHeight);
  EXPECT_GT(cv::countNonZero(m), 0) << r.out;
  EXPECT_EQ(cv::countNonZero(m.rowRange(0, row)), 0);
}

TEST(SegmentCli, BadInputsExitWithTheCliCodes) {
  const Fixture& f = scenes();
  const std::string out = shell_quoted(tmpdir() + "/out_bad");
  EXPECT_EQ(segment(shell_quoted(tmpdir() + "/missing") + " --out " + out + " --horizon 200").code, cli::kExitInput);
  EXPECT_EQ(segment(shell_quoted(f.images) + " --out " + out + " --horizon 200 --attitude x.csv").code, cli::kExitUsage);
  EXPECT_EQ(segment(shell_quoted(f.images) + " --out " + out).code, cli::kExitUsage);
  EXPECT_EQ(segment(shell_quoted(f.images) + " --horizon 200").code, cli::kExitUsage);
  EXPECT_EQ(segment(shell_quoted(f.images) + " --out " + out + " --horizon 200 --bogus").code, cli::kExitUsage);
  EXPECT_EQ(segment(shell_quoted(f.images) + " --out " + out + " --horizon 200 --gt " + shell_quoted(tmpdir() + "/nogt")).code,
            cli::kExitInput);
  EXPECT_EQ(segment("--help").code, cli::kExitOk);
  // An empty folder, and one holding an unreadable PNG.
  const std::string empty = tmpdir() + "/empty", broken = tmpdir() + "/broken";
  ASSERT_EQ(std::system(("mkdir -p " + shell_quoted(empty) + " " + shell_quoted(broken)).c_str()), 0);
  EXPECT_EQ(segment(shell_quoted(empty) + " --out " + out + " --horizon 200").code, cli::kExitInput);
  std::ofstream(broken + "/bad.png") << "this is not a PNG\n";
  const CliRun b = segment(shell_quoted(broken) + " --out " + out + " --horizon 200");
  EXPECT_EQ(b.code, cli::kExitInput) << b.out;
  EXPECT_NE(b.out.find("bad.png"), std::string::npos) << b.out;
}

}  // namespace
}  // namespace rivermap

// End to end against the simulator: a short smoke mission at 2 Hz camera,
// replayed through the module with ground-truth poses; every output is compared
// with rt/gt/river_mask of the same timestamp (eval's definition: river =
// value >= 127 and != 255), beside the baseline "everything below the true
// horizon is river". Prints the descriptor ablation, the paper's four variants
// and the dense-reflection ones.
// Tuning aids (environment): RIVERSEG_RECORDING=FILE.mcap grades an existing
// recording (e.g. a river2km at 2 Hz) instead of the short mission;
// RIVERSEG_DUMP=DIR writes, for every RIVERSEG_DUMP_EVERY-th frame (default
// 20), DIR/fNNNN.png: on the left the training examples below the horizon
// (GMM positive green, reflection match yellow, novelty negative magenta) and
// each patch's P(river) as a grey dot, on the right the misses tinted (missed
// river red, false river yellow); RIVERSEG_SWEEP runs extra configurations;
// RIVERSEG_QUICK skips the ablation and the variants, RIVERSEG_SWEEP_ONLY
// everything but the sweep.
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <cmath>
#include <cstdio>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "modules/river_segmentation/river_segmentation.hpp"
#include "platform/record/recording.hpp"
#include "platform/runtime/replay_scheduler.hpp"
#include "tools/sim/sim.hpp"

namespace rivermap::modules {
namespace {

constexpr std::uint64_t kSeed = 1;
constexpr double kDuration_s = 9.0;  // 18 frames at 2 Hz
constexpr double kCameraRate_hz = 2.0;

struct Mask {
  std::vector<std::uint8_t> mask;
  int w = 0, h = 0;
  float row = NAN, slope = NAN;
};

struct Score {
  double error_pct = 0, baseline_pct = 0, ms_per_frame = 0;
  int frames = 0;
};

class SimSegmentation : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (const char* given = std::getenv("RIVERSEG_RECORDING")) {
      path_ = given;
      owned_ = false;
    } else {
      path_ = "/tmp/rivermap_river_segmentation_" + std::to_string(::getpid()) + ".mcap";
      sim::SimReport rep;
      ASSERT_TRUE(sim::simulate(sim::SimOptions{.mission = sim::Mission::kSmoke, .seed = kSeed,
                                                .duration_limit_s = kDuration_s, .camera_rate_hz = kCameraRate_hz},
                                path_, &rep)
                      .is_ok());
    }
    record::McapInput in;
    ASSERT_TRUE(in.open(path_).is_ok());
    runtime::InputSource::Item item{};
    msg::GtRiverMask m;
    while (in.next(item)) {
      if (item.topic != msgs::TopicId::gt_river_mask) continue;
      ASSERT_TRUE(msgs::topic_info(item.topic).codec->deserialize(item.cdr, &m).is_ok());
      masks_[m.timestamp_sample()] = Mask{m.mask(), m.width_px(), m.height_px(), m.horizon_row_px(), m.horizon_slope()};
    }
    ASSERT_GE(masks_.size(), 10u);
  }
  static void TearDownTestSuite() {
    if (owned_) std::remove(path_.c_str());
  }

  static Score run(const std::string& options) {
    const std::string yaml = "river_segmentation:\n  rate_hz: 15\n" + options;
    Result<config::Config> cfg = config::Config::load_string(yaml, "sim.yaml");
    EXPECT_TRUE(cfg.is_ok()) << cfg.status().to_string();
    struct Sink final : runtime::OutputSink {
      std::uint64_t pixels = 0, errors = 0, baseline = 0, false_river = 0, missed_river = 0;
      int frames = 0;
      const RiverSegmentation* module = nullptr;
      const char* dump = std::getenv("RIVERSEG_DUMP");
      int dump_every = std::getenv("RIVERSEG_DUMP_EVERY") ? std::atoi(std::getenv("RIVERSEG_DUMP_EVERY")) : 20;
      std::vector<std::uint8_t> miss;  // full resolution: 0 right, 1 missed river, 2 false river
      void on_output(const msgs::TopicInfo& topic, const void* msg, std::span<const std::byte>) override {
        if (topic.id != msgs::TopicId::river_probability) return;
        const auto& o = *static_cast<const msg::RiverProbabilityImage*>(msg);
        const auto it = masks_.find(o.timestamp_sample());
        if (it == masks_.end()) return;
        const Mask& m = it->second;
        EXPECT_EQ(o.width_px(), m.w);
        EXPECT_EQ(o.height_px(), m.h);
        EXPECT_NEAR(o.horizon_row_px(), m.row, 0.05);
        ++frames;
        const bool dumping = dump != nullptr && dump_every > 0 && frames % dump_every == 0;
        if (dumping) miss.assign(m.mask.size(), 0);
        const double cu = 0.5 * (m.w - 1);
        for (int v = 0; v < m.h; ++v) {
          for (int u = 0; u < m.w; ++u) {
            const std::size_t i = static_cast<std::size_t>(v * m.w + u);
            const std::uint8_t p = o.probability()[i];
            const bool truth = m.mask[i] != 0;
            const bool river = p >= 127 && p != 255;
            errors += river != truth ? 1u : 0u;
            false_river += river && !truth ? 1u : 0u;
            missed_river += !river && truth ? 1u : 0u;
            if (dumping) miss[i] = static_cast<std::uint8_t>(truth == river ? 0 : (truth ? 1 : 2));
            const bool base = !std::isnan(m.row) && v > m.row + m.slope * (u - cu);
            baseline += base != truth ? 1u : 0u;
            ++pixels;
          }
        }
        if (dumping) write_dump(m);
      }
      void write_dump(const Mask& m) const {
        const SegmenterParams& p = module->segmenter().params();
        cv::Mat img(p.height_px, p.width_px, CV_8UC3, const_cast<std::uint8_t*>(module->working_bgr()));
        cv::Mat out = img.clone();
        for (int v = 0; v < p.height_px; ++v) {
          for (int u = 0; u < p.width_px; ++u) {
            const std::size_t i = static_cast<std::size_t>(v * m.h / p.height_px * m.w + u * m.w / p.width_px);
            if (miss[i] == 0) continue;
            cv::Vec3b& px = out.at<cv::Vec3b>(v, u);
            const cv::Vec3b tint = miss[i] == 1 ? cv::Vec3b(0, 0, 255) : cv::Vec3b(0, 255, 255);
            for (int c = 0; c < 3; ++c) px[c] = static_cast<std::uint8_t>((px[c] + tint[c]) / 2);
          }
        }
        // The left half: the training examples and P(river) (header comment).
        cv::Mat left = img.clone();
        const RiverSegmenter& seg = module->segmenter();
        const int ps = p.patch_px;
        for (int c = 0; c < seg.patches_x() * seg.patches_y(); ++c) {
          const int x0 = (c % seg.patches_x()) * ps, y0 = (c / seg.patches_x()) * ps;
          const std::uint8_t lab = seg.patch_label()[static_cast<std::size_t>(c)];
          if (seg.patch_side()[static_cast<std::size_t>(c)] != 0) {
            const int shade = static_cast<int>(255.0f * seg.patch_probability()[static_cast<std::size_t>(c)]);
            cv::rectangle(left, cv::Rect(x0 + ps / 2 - 2, y0 + ps / 2 - 2, 4, 4), cv::Scalar(shade, shade, shade), cv::FILLED);
          }
          const cv::Scalar colour = lab == 1 ? cv::Scalar(0, 255, 0) : lab == 3 ? cv::Scalar(0, 255, 255)
                                  : lab == 4 ? cv::Scalar(255, 0, 255) : cv::Scalar(-1, 0, 0);
          if (colour[0] >= 0) cv::rectangle(left, cv::Rect(x0 + 1, y0 + 1, ps - 2, ps - 2), colour, 1);
        }
        cv::Mat both;
        cv::hconcat(left, out, both);
        char name[32];
        std::snprintf(name, sizeof name, "/f%04d.png", frames);
        EXPECT_TRUE(cv::imwrite(std::string(dump) + name, both));
      }
    } sink;
    RiverSegmentation module;
    sink.module = &module;
    runtime::ReplayScheduler scheduler(*cfg);
    scheduler.add_module(module);
    scheduler.add_sink(sink);
    EXPECT_TRUE(scheduler.configure().is_ok());
    record::McapInput in;
    EXPECT_TRUE(in.open(path_).is_ok());
    const auto t0 = std::chrono::steady_clock::now();
    EXPECT_TRUE(scheduler.run(in).is_ok());
    const double wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    scheduler.stop();
    std::printf("    false river %.2f%%, missed river %.2f%%\n", 100.0 * static_cast<double>(sink.false_river) / static_cast<double>(std::max<std::uint64_t>(sink.pixels, 1)),
                100.0 * static_cast<double>(sink.missed_river) / static_cast<double>(std::max<std::uint64_t>(sink.pixels, 1)));
    Score s;
    s.frames = sink.frames;
    s.error_pct = 100.0 * static_cast<double>(sink.errors) / static_cast<double>(std::max<std::uint64_t>(sink.pixels, 1));
    s.baseline_pct = 100.0 * static_cast<double>(sink.baseline) / static_cast<double>(std::max<std::uint64_t>(sink.pixels, 1));
    s.ms_per_frame = 1000.0 * wall_s / std::max(sink.frames, 1);  // includes reading the recording
    return s;
  }

  static inline std::string path_;
  static inline bool owned_ = true;
  static inline std::map<std::uint64_t, Mask> masks_;
};

TEST_F(SimSegmentation, BeatsTheHorizonBaselineAndReportsTheVariants) {
  // RIVERSEG_SWEEP="k: v,k: v;..." runs extra configurations (tuning aid).
  if (const char* sweep = std::getenv("RIVERSEG_SWEEP")) {
    std::string all = sweep;
    for (std::size_t a = 0; a < all.size();) {
      std::size_t b = all.find(';', a);
      if (b == std::string::npos) b = all.size();
      std::string item = all.substr(a, b - a), yaml;
      for (std::size_t c = 0; c < item.size();) {
        std::size_t e = item.find(',', c);
        if (e == std::string::npos) e = item.size();
        yaml += "  " + item.substr(c, e - c) + "\n";
        c = e + 1;
      }
      const Score s = run(yaml);
      std::printf("sweep [%s]: seg error %.2f%% (baseline %.2f%%)\n", item.c_str(), s.error_pct, s.baseline_pct);
      a = b + 1;
    }
  }
  if (std::getenv("RIVERSEG_SWEEP_ONLY") != nullptr) return;
  const Score dflt = run("");
  std::printf("default (lbp, reflections, adaptive): %d frames, seg error %.2f%%, baseline %.2f%%, %.1f ms/frame incl. replay\n",
              dflt.frames, dflt.error_pct, dflt.baseline_pct, dflt.ms_per_frame);
  EXPECT_GE(dflt.frames, 10);
  EXPECT_LT(dflt.error_pct, 0.5 * dflt.baseline_pct);
  if (std::getenv("RIVERSEG_QUICK") != nullptr) return;  // the default configuration only

  // The paper's river examples (GMM-confident patches), no reflection of either kind.
  const std::string paper = "  positives: gmm\n  dense_reflections: false\n  reflection_floor: 0\n";
  std::printf("descriptor ablation (memoryless, no reflections, GMM examples):\n");
  for (const char* t : {"none", "gradient", "lbp", "both"}) {
    const Score s = run(paper + "  reflections: false\n  adaptive: false\n  texture: " + t + "\n");
    std::printf("  texture %-8s seg error %.2f%% (baseline %.2f%%)\n", t, s.error_pct, s.baseline_pct);
  }
  std::printf("variants (texture lbp):\n");
  double paper_full = 0.0;
  for (const char* a : {"false", "true"}) {
    for (const char* r : {"false", "true"}) {
      const Score s = run(paper + "  adaptive: " + a + "\n  reflections: " + r + "\n");
      std::printf("  paper: adaptive %-5s corner reflections %-5s seg error %.2f%% (baseline %.2f%%)\n", a, r,
                  s.error_pct, s.baseline_pct);
      if (std::string(a) == "true" && std::string(r) == "true") paper_full = s.error_pct;
    }
  }
  const Score memoryless = run("  adaptive: false\n");
  std::printf("  dense reflections, reflection examples: adaptive false seg error %.2f%%; adaptive true (default) %.2f%%\n",
              memoryless.error_pct, dflt.error_pct);
  EXPECT_LT(dflt.error_pct, paper_full);
}

}  // namespace
}  // namespace rivermap::modules

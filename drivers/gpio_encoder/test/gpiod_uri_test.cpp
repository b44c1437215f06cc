// parse_gpiod_uri and the "gpio_encoder" config section.
#include <gtest/gtest.h>

#include <string>

#include "drivers/gpio_encoder/gpio_encoder_driver.hpp"

namespace rivermap::drivers::gpio_encoder {
namespace {

TEST(GpiodUri, EncoderLines) {
  auto r = parse_gpiod_uri("gpiod://gpiochip0?a=17&b=18&index=27");
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_EQ(r->chip, "gpiochip0");
  EXPECT_EQ(r->line_a, 17);
  EXPECT_EQ(r->line_b, 18);
  EXPECT_EQ(r->line_index, 27);
  EXPECT_EQ(r->line_laser_sync, -1);
  EXPECT_EQ(r->line_camera_strobe, -1);
  EXPECT_EQ(r->decoder.counts_per_rev, 4096);  // the base's
}

TEST(GpiodUri, AllKeysOntoABase) {
  DriverConfig base;
  base.line_laser_sync = 3;  // lines the URI leaves out are unused
  base.decoder.debounce_ns = 777;
  auto r = parse_gpiod_uri("gpiod://gpiochip1?camera_strobe=23&cpr=2048&index=0&b=18&a=17", base);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_EQ(r->chip, "gpiochip1");
  EXPECT_EQ(r->line_a, 17);
  EXPECT_EQ(r->line_b, 18);
  EXPECT_EQ(r->line_index, 0);
  EXPECT_EQ(r->line_laser_sync, -1);
  EXPECT_EQ(r->line_camera_strobe, 23);
  EXPECT_EQ(r->decoder.counts_per_rev, 2048);
  EXPECT_EQ(r->decoder.debounce_ns, 777);

  auto p = parse_gpiod_uri("gpiod:///dev/gpiochip2?laser_sync=5&camera_strobe=6");
  ASSERT_TRUE(p.is_ok()) << p.status().to_string();
  EXPECT_EQ(p->chip, "/dev/gpiochip2");
  EXPECT_EQ(p->line_a, -1);
  EXPECT_EQ(p->line_laser_sync, 5);
  EXPECT_EQ(p->line_camera_strobe, 6);
}

// Each bad URI fails with kConfig and a message naming the culprit.
TEST(GpiodUri, BadUrisNameTheKey) {
  const struct {
    const char* uri;
    const char* expect;
  } cases[] = {
      {"http://gpiochip0?a=1&b=2", "must start with gpiod://"},
      {"gpiod://?a=1&b=2", "no chip"},
      {"gpiod://gpiochip0", "no line in use"},
      {"gpiod://gpiochip0?", "empty query"},
      {"gpiod://gpiochip0?a=17&b=18&foo=3", "unknown key 'foo'"},
      {"gpiod://gpiochip0?a=x1&b=18", "key 'a' = 'x1' is not a line offset"},
      {"gpiod://gpiochip0?a=-1&b=18", "key 'a' = '-1' is not a line offset"},
      {"gpiod://gpiochip0?a=70000&b=18", "key 'a' = '70000'"},
      {"gpiod://gpiochip0?a=17&b=18&cpr=3", "key 'cpr' = '3' is not a count per revolution"},
      {"gpiod://gpiochip0?a=17&b=18&cpr=", "key 'cpr' has no value"},
      {"gpiod://gpiochip0?a&b=18", "key 'a' has no value"},
      {"gpiod://gpiochip0?a=17&a=18", "key 'a' given twice"},
      {"gpiod://gpiochip0?a=17", "key 'b' is missing"},
      {"gpiod://gpiochip0?b=18&laser_sync=2", "key 'a' is missing"},
      {"gpiod://gpiochip0?index=27", "key 'index' needs key 'a' and key 'b'"},
      {"gpiod://gpiochip0?a=17&b=17", "key 'b' = 17 is the same line as key 'a'"},
      {"gpiod://gpiochip0?a=17&b=18&laser_sync=18", "key 'laser_sync' = 18 is the same line as key 'b'"},
      {"gpiod://gpiochip0?a=17&b=18&", "stray '&'"},
      {"gpiod://gpiochip0?a=17&&b=18", "stray '&'"},
      {"gpiod://gpio chip?a=17&b=18", "bad character"},
  };
  for (const auto& c : cases) {
    auto r = parse_gpiod_uri(c.uri);
    ASSERT_FALSE(r.is_ok()) << c.uri;
    EXPECT_EQ(r.status().code(), ErrorCode::kConfig) << c.uri;
    EXPECT_NE(r.status().message().find(c.expect), std::string::npos) << c.uri << " -> " << r.status().message();
    EXPECT_NE(r.status().message().find(c.uri), std::string::npos) << "names the URI: " << r.status().message();
  }
}

TEST(GpioEncoderConfig, SectionKeysAndDefaults) {
  ASSERT_TRUE(config::Config::validate_specs("gpio_encoder", kDriverParams).is_ok());
  auto cfg = config::Config::load_string(
      "gpio_encoder:\n"
      "  chip: gpiochip3\n"
      "  line_a: 17\n"
      "  line_b: 18\n"
      "  line_index: 27\n"
      "  line_laser_sync: 22\n"
      "  counts_per_rev: 2048\n"
      "  debounce_ns: 2000\n"
      "  stall_timeout_ms: 300\n"
      "  publish_every_edges: 16\n"
      "  publish_period_ms: 0\n"
      "  camera_strobe_rate_hz: 5\n");
  ASSERT_TRUE(cfg.is_ok()) << cfg.status().to_string();
  auto c = GpioEncoderDriver::config_from(*cfg);
  ASSERT_TRUE(c.is_ok()) << c.status().to_string();
  EXPECT_EQ(c->chip, "gpiochip3");
  EXPECT_EQ(c->line_a, 17);
  EXPECT_EQ(c->line_b, 18);
  EXPECT_EQ(c->line_index, 27);
  EXPECT_EQ(c->line_laser_sync, 22);
  EXPECT_EQ(c->line_camera_strobe, -1);
  EXPECT_EQ(c->decoder.counts_per_rev, 2048);
  EXPECT_EQ(c->decoder.debounce_ns, 2000);
  EXPECT_EQ(c->decoder.stall_timeout_ns, 300'000'000);
  EXPECT_EQ(c->decoder.index_tolerance_counts, 1);
  EXPECT_TRUE(c->decoder.expect_rotation);
  EXPECT_FALSE(c->decoder.invert_direction);
  EXPECT_EQ(c->publish_every_edges, 16);
  EXPECT_EQ(c->publish_period_ns, 0);
  EXPECT_DOUBLE_EQ(c->sync.laser_rate_hz, 40.0);
  EXPECT_DOUBLE_EQ(c->sync.camera_rate_hz, 5.0);
  EXPECT_DOUBLE_EQ(c->sync.tolerance, 0.25);
}

TEST(GpioEncoderConfig, UriKey) {
  auto cfg = config::Config::load_string(
      "gpio_encoder:\n  uri: gpiod://gpiochip0?a=17&b=18&index=27&cpr=1024\n  debounce_ns: 1000\n");
  ASSERT_TRUE(cfg.is_ok()) << cfg.status().to_string();
  auto c = GpioEncoderDriver::config_from(*cfg);
  ASSERT_TRUE(c.is_ok()) << c.status().to_string();
  EXPECT_EQ(c->line_a, 17);
  EXPECT_EQ(c->line_index, 27);
  EXPECT_EQ(c->decoder.counts_per_rev, 1024);
  EXPECT_EQ(c->decoder.debounce_ns, 1000);
}

TEST(GpioEncoderConfig, ErrorsNameTheKey) {
  const struct {
    const char* yaml;
    const char* expect;
  } cases[] = {
      {"gpio_encoder:\n  line_a: 17\n", "gpio_encoder.line_b is missing"},
      {"gpio_encoder:\n  line_index: 4\n", "gpio_encoder.line_index needs gpio_encoder.line_a"},
      {"gpio_encoder:\n", "no line in use"},
      {"gpio_encoder:\n  line_a: 1\n  line_b: 2\n  line_camera_strobe: 2\n",
       "gpio_encoder.line_camera_strobe = 2 is the same line as gpio_encoder.line_b"},
      {"gpio_encoder:\n  uri: gpiod://gpiochip0?a=1&b=2\n  line_a: 1\n", "gpio_encoder.uri and gpio_encoder.line_a"},
      {"gpio_encoder:\n  uri: gpiod://gpiochip0?a=1&b=2&bogus=1\n", "gpio_encoder.uri: gpiod URI"},
      {"gpio_encoder:\n  line_a: 1\n  line_b: 2\n  chip: ''\n", "gpio_encoder.chip"},
      {"gpio_encoder:\n  line_a: 1\n  line_b: 2\n  counts_per_rev: 2\n", "gpio_encoder.counts_per_rev"},
      {"gpio_encoder:\n  line_aa: 1\n", "line_aa"},
  };
  for (const auto& c : cases) {
    auto cfg = config::Config::load_string(c.yaml);
    ASSERT_TRUE(cfg.is_ok()) << cfg.status().to_string();
    auto r = GpioEncoderDriver::config_from(*cfg);
    ASSERT_FALSE(r.is_ok()) << c.yaml;
    EXPECT_EQ(r.status().code(), ErrorCode::kConfig);
    EXPECT_NE(r.status().message().find(c.expect), std::string::npos) << c.yaml << " -> " << r.status().message();
  }
}

}  // namespace
}  // namespace rivermap::drivers::gpio_encoder

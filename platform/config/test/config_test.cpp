#include "platform/config/config.hpp"

#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <unistd.h>

namespace rivermap::config {
namespace {

using T = ParamType;

constexpr std::array<ParamSpec, 9> kLaser{{
    {.key = "min_range_m", .type = T::kDouble, .unit = "m", .default_value = "0.1", .min = 0.05,
     .max = 30.0, .description = "Points closer than this are dropped"},
    {.key = "max_iterations", .type = T::kInt, .unit = "1", .default_value = "30", .min = 1,
     .max = 100, .description = "ICP iteration cap"},
    {.key = "rate_hz", .type = T::kDouble, .unit = "Hz", .default_value = "10", .min = 0.1,
     .max = 400, .description = "Output rate"},
    {.key = "use_imu", .type = T::kBool, .unit = "", .default_value = "true",
     .description = "Deskew with the IMU"},
    {.key = "frame_id", .type = T::kString, .unit = "", .default_value = "lidar",
     .description = "Frame of the output cloud"},
    {.key = "compression", .type = T::kEnum, .unit = "", .default_value = "zstd",
     .choices = "none|zstd|lz4", .description = "Log compression"},
    {.key = "offset_m", .type = T::kDoubleList, .unit = "m", .default_value = "[0, 0, 0.5]",
     .min = -10, .max = 10, .min_len = 3, .max_len = 3, .description = "Sensor offset x, y, z"},
    {.key = "weights", .type = T::kDoubleList, .unit = "1", .default_value = "[0.5, 0.5]",
     .min = 0, .max = 1, .min_len = 2, .max_len = 4, .description = "Channel weights"},
    {.key = "topics", .type = T::kStringList, .unit = "", .default_value = "[points]",
     .min_len = 1, .description = "Input topics"},
}};

constexpr std::string_view kName = "laser_registration";

// The config rejection for `yaml` in section laser_registration, as to_string().
std::string laser_error(const std::string& yaml) {
  auto cfg = Config::load_string(yaml, "mission.yaml");
  if (!cfg) return "load failed: " + cfg.status().to_string();
  auto sec = cfg->section(kName, kLaser);
  if (sec) return "accepted";
  EXPECT_EQ(sec.status().code(), ErrorCode::kConfig);
  return sec.status().to_string();
}

std::string laser_key(const std::string& line) {
  return laser_error("laser_registration:\n  " + line + "\n");
}

std::string load_error(const std::string& yaml) {
  auto cfg = Config::load_string(yaml, "mission.yaml");
  if (cfg) return "accepted";
  return cfg.status().to_string();
}

void expect_defaults(const Section& s) {
  EXPECT_EQ(s.name(), "laser_registration");
  EXPECT_EQ(s.get_double("min_range_m"), 0.1);
  EXPECT_EQ(s.get_int("max_iterations"), 30);
  EXPECT_EQ(s.get_double("rate_hz"), 10.0);
  EXPECT_TRUE(s.get_bool("use_imu"));
  EXPECT_EQ(s.get_string("frame_id"), "lidar");
  EXPECT_EQ(s.get_string("compression"), "zstd");
  EXPECT_EQ(s.get_enum_index("compression"), 1u);
  EXPECT_EQ(std::vector<double>(s.get_doubles("offset_m").begin(), s.get_doubles("offset_m").end()),
            (std::vector<double>{0, 0, 0.5}));
  EXPECT_EQ(std::vector<double>(s.get_doubles("weights").begin(), s.get_doubles("weights").end()),
            (std::vector<double>{0.5, 0.5}));
  ASSERT_EQ(s.get_strings("topics").size(), 1u);
  EXPECT_EQ(s.get_strings("topics")[0], "points");
  for (const ParamSpec& p : kLaser) EXPECT_FALSE(s.is_set(p.key)) << p.key;
}

// ------------------------------------------------------------------ defaults

TEST(ConfigDefaults, EmptyConfigTakesEveryDefault) {
  const Config cfg = Config::empty();
  auto sec = cfg.section(kName, kLaser);
  ASSERT_TRUE(sec) << sec.status().to_string();
  expect_defaults(*sec);
  EXPECT_TRUE(cfg.unclaimed_sections().empty());
}

TEST(ConfigDefaults, MissingSectionTakesDefaults) {
  auto cfg = Config::load_string("other:\n  x: 1\n", "mission.yaml");
  ASSERT_TRUE(cfg) << cfg.status().to_string();
  auto sec = cfg->section(kName, kLaser);
  ASSERT_TRUE(sec) << sec.status().to_string();
  expect_defaults(*sec);
}

TEST(ConfigDefaults, EmptySectionAndEmptyFileTakeDefaults) {
  for (const char* yaml : {"laser_registration:\n", "laser_registration: {}\n", "", "# nothing\n"}) {
    auto cfg = Config::load_string(yaml);
    ASSERT_TRUE(cfg) << yaml << ": " << cfg.status().to_string();
    auto sec = cfg->section(kName, kLaser);
    ASSERT_TRUE(sec) << yaml << ": " << sec.status().to_string();
    expect_defaults(*sec);
  }
}

TEST(ConfigDefaults, MissingKeysTakeDefaultsGivenKeysOverride) {
  auto cfg = Config::load_string("laser_registration:\n  min_range_m: 0.5\n  compression: lz4\n");
  ASSERT_TRUE(cfg);
  auto sec = cfg->section(kName, kLaser);
  ASSERT_TRUE(sec) << sec.status().to_string();
  EXPECT_EQ(sec->get_double("min_range_m"), 0.5);
  EXPECT_TRUE(sec->is_set("min_range_m"));
  EXPECT_EQ(sec->get_string("compression"), "lz4");
  EXPECT_EQ(sec->get_enum_index("compression"), 2u);
  EXPECT_EQ(sec->get_int("max_iterations"), 30);
  EXPECT_FALSE(sec->is_set("max_iterations"));
  EXPECT_EQ(sec->get_string("frame_id"), "lidar");
}

// ------------------------------------------------------------------ values

TEST(ConfigValues, EveryTypeParses) {
  auto cfg = Config::load_string(
      "laser_registration:\n"
      "  min_range_m: 1\n"            // a YAML int for a double
      "  max_iterations: 0x10\n"      // hex int
      "  rate_hz: 2.5e1\n"
      "  use_imu: False\n"
      "  frame_id: \"base link\"\n"
      "  compression: none\n"
      "  offset_m: [-1.5, .5, 10]\n"
      "  weights:\n"
      "    - 0\n"
      "    - 0.25\n"
      "    - 1\n"
      "  topics: [a, 'b c']\n");
  ASSERT_TRUE(cfg) << cfg.status().to_string();
  auto sec = cfg->section(kName, kLaser);
  ASSERT_TRUE(sec) << sec.status().to_string();
  EXPECT_EQ(sec->get_double("min_range_m"), 1.0);
  EXPECT_EQ(sec->get_int("max_iterations"), 16);
  EXPECT_EQ(sec->get_double("rate_hz"), 25.0);
  EXPECT_FALSE(sec->get_bool("use_imu"));
  EXPECT_EQ(sec->get_string("frame_id"), "base link");
  EXPECT_EQ(sec->get_string("compression"), "none");
  EXPECT_EQ(sec->get_enum_index("compression"), 0u);
  const auto off = sec->get_doubles("offset_m");
  EXPECT_EQ(std::vector<double>(off.begin(), off.end()), (std::vector<double>{-1.5, 0.5, 10}));
  const auto w = sec->get_doubles("weights");
  EXPECT_EQ(std::vector<double>(w.begin(), w.end()), (std::vector<double>{0, 0.25, 1}));
  const auto topics = sec->get_strings("topics");
  EXPECT_EQ(std::vector<std::string>(topics.begin(), topics.end()),
            (std::vector<std::string>{"a", "b c"}));
  for (const ParamSpec& p : kLaser) EXPECT_TRUE(sec->is_set(p.key)) << p.key;
}

TEST(ConfigValues, RangeIsInclusive) {
  EXPECT_EQ(laser_key("min_range_m: 0.05"), "accepted");
  EXPECT_EQ(laser_key("min_range_m: 30"), "accepted");
  EXPECT_EQ(laser_key("max_iterations: 1"), "accepted");
  EXPECT_EQ(laser_key("max_iterations: 100"), "accepted");
}

TEST(ConfigValues, NonFiniteOnlyWhenAllowed) {
  EXPECT_EQ(laser_key("min_range_m: .nan"),
            "config error: mission.yaml:2:3: key 'laser_registration.min_range_m' = .nan is not "
            "finite; expected a double in [0.05, 30] m");
  EXPECT_EQ(laser_key("rate_hz: .inf"),
            "config error: mission.yaml:2:3: key 'laser_registration.rate_hz' = .inf is not "
            "finite; expected a double in [0.1, 400] Hz");
  EXPECT_EQ(laser_key("rate_hz: 1e999"),
            "config error: mission.yaml:2:3: key 'laser_registration.rate_hz' = 1e999 cannot be "
            "represented as a double; expected a double in [0.1, 400] Hz");

  constexpr std::array<ParamSpec, 1> kOpt{{
      {.key = "timeout_s", .type = T::kDouble, .unit = "s", .default_value = ".nan", .min = 0,
       .description = "NaN: no timeout", .allow_nonfinite = true},
  }};
  auto cfg = Config::load_string("io:\n  timeout_s: .inf\n");
  ASSERT_TRUE(cfg);
  auto sec = cfg->section("io", kOpt);
  ASSERT_TRUE(sec) << sec.status().to_string();
  EXPECT_TRUE(std::isinf(sec->get_double("timeout_s")));
  auto def = Config::empty().section("io", kOpt);
  ASSERT_TRUE(def) << def.status().to_string();
  EXPECT_TRUE(std::isnan(def->get_double("timeout_s")));
  // An allowed infinity still has to be inside the range.
  auto neg = Config::load_string("io:\n  timeout_s: -.inf\n")->section("io", kOpt);
  ASSERT_FALSE(neg);
  EXPECT_EQ(neg.status().to_string(),
            "config error: <string>:2:3: key 'io.timeout_s' = -.inf is outside the allowed range "
            "[0, inf] s");
}

TEST(ConfigValues, SectionCanBeReadTwiceAndCopiesShareClaims) {
  auto cfg = Config::load_string("laser_registration: {min_range_m: 2}\nother: {}\n");
  ASSERT_TRUE(cfg);
  const Config copy = *cfg;
  ASSERT_TRUE(copy.section(kName, kLaser));
  auto again = cfg->section(kName, kLaser);
  ASSERT_TRUE(again);
  EXPECT_EQ(again->get_double("min_range_m"), 2.0);
  EXPECT_EQ(cfg->unclaimed_sections(), std::vector<std::string>{"other"});
  EXPECT_EQ(cfg->sections(), (std::vector<std::string>{"laser_registration", "other"}));
}

// ------------------------------------------------------------------ range errors

TEST(ConfigErrors, OutOfRangeLow) {
  EXPECT_EQ(laser_error("# mission\nlaser_registration:\n  rate_hz: 5\n  min_range_m: -1\n"),
            "config error: mission.yaml:4:3: key 'laser_registration.min_range_m' = -1 is outside "
            "the allowed range [0.05, 30] m");
  EXPECT_EQ(laser_key("max_iterations: 0"),
            "config error: mission.yaml:2:3: key 'laser_registration.max_iterations' = 0 is "
            "outside the allowed range [1, 100]");
}

TEST(ConfigErrors, OutOfRangeHigh) {
  EXPECT_EQ(laser_key("rate_hz: 400.5"),
            "config error: mission.yaml:2:3: key 'laser_registration.rate_hz' = 400.5 is outside "
            "the allowed range [0.1, 400] Hz");
  EXPECT_EQ(laser_key("max_iterations: 101"),
            "config error: mission.yaml:2:3: key 'laser_registration.max_iterations' = 101 is "
            "outside the allowed range [1, 100]");
}

TEST(ConfigErrors, ListElementOutOfRangeNamesIndexAndElementPosition) {
  EXPECT_EQ(laser_key("offset_m: [1, 20, 3]"),
            "config error: mission.yaml:2:17: key 'laser_registration.offset_m[1]' = 20 is outside "
            "the allowed range [-10, 10] m");
  EXPECT_EQ(laser_error("laser_registration:\n  weights:\n    - 0.5\n    - abc\n"),
            "config error: mission.yaml:4:7: key 'laser_registration.weights[1]' = abc is not a "
            "number; expected a double in [0, 1]");
}

// ------------------------------------------------------------------ type errors

TEST(ConfigErrors, WrongType) {
  EXPECT_EQ(laser_key("min_range_m: abc"),
            "config error: mission.yaml:2:3: key 'laser_registration.min_range_m' = abc is not a "
            "number; expected a double in [0.05, 30] m");
  EXPECT_EQ(laser_key("min_range_m: \"0.5\""),
            "config error: mission.yaml:2:3: key 'laser_registration.min_range_m' = \"0.5\" is not "
            "a number; expected a double in [0.05, 30] m");
  EXPECT_EQ(laser_key("min_range_m: [1]"),
            "config error: mission.yaml:2:3: key 'laser_registration.min_range_m' is a list; "
            "expected a double in [0.05, 30] m");
  EXPECT_EQ(laser_key("rate_hz: {a: 1}"),
            "config error: mission.yaml:2:3: key 'laser_registration.rate_hz' is a mapping; "
            "expected a double in [0.1, 400] Hz");
  EXPECT_EQ(laser_key("use_imu: yes"),
            "config error: mission.yaml:2:3: key 'laser_registration.use_imu' = yes is not a "
            "boolean; expected true or false");
  EXPECT_EQ(laser_key("frame_id: [a, b]"),
            "config error: mission.yaml:2:3: key 'laser_registration.frame_id' is a list; "
            "expected a string");
  EXPECT_EQ(laser_key("offset_m: 5"),
            "config error: mission.yaml:2:3: key 'laser_registration.offset_m' = 5 is not a list; "
            "expected a list of exactly 3 doubles, each in [-10, 10] m");
  EXPECT_EQ(laser_key("topics: [a, [b]]"),
            "config error: mission.yaml:2:15: key 'laser_registration.topics[1]' is a list; "
            "expected a string");
}

TEST(ConfigErrors, KeyWithoutValue) {
  EXPECT_EQ(laser_key("min_range_m:"),
            "config error: mission.yaml:2:3: key 'laser_registration.min_range_m' has no value; "
            "expected a double in [0.05, 30] m");
  EXPECT_EQ(laser_key("frame_id: ~"),
            "config error: mission.yaml:2:3: key 'laser_registration.frame_id' has no value; "
            "expected a string");
}

TEST(ConfigErrors, FloatForIntIsRejected) {
  EXPECT_EQ(laser_key("max_iterations: 5.0"),
            "config error: mission.yaml:2:3: key 'laser_registration.max_iterations' = 5.0 is not "
            "an integer; expected an integer in [1, 100]");
  EXPECT_EQ(laser_key("max_iterations: 1e1"),
            "config error: mission.yaml:2:3: key 'laser_registration.max_iterations' = 1e1 is not "
            "an integer; expected an integer in [1, 100]");
  EXPECT_EQ(laser_key("max_iterations: 99999999999999999999"),
            "config error: mission.yaml:2:3: key 'laser_registration.max_iterations' = "
            "99999999999999999999 does not fit in a 64-bit integer; expected an integer in [1, 100]");
}

TEST(ConfigErrors, BadEnumListsTheChoices) {
  EXPECT_EQ(laser_key("compression: gzip"),
            "config error: mission.yaml:2:3: key 'laser_registration.compression' = gzip is not "
            "one of {none, zstd, lz4}");
  EXPECT_EQ(laser_key("compression: ZSTD"),
            "config error: mission.yaml:2:3: key 'laser_registration.compression' = ZSTD is not "
            "one of {none, zstd, lz4}");
}

TEST(ConfigErrors, ListLength) {
  EXPECT_EQ(laser_key("offset_m: [1, 2]"),
            "config error: mission.yaml:2:3: key 'laser_registration.offset_m' has 2 elements; "
            "expected a list of exactly 3 doubles, each in [-10, 10] m");
  EXPECT_EQ(laser_key("offset_m: [1, 2, 3, 4]"),
            "config error: mission.yaml:2:3: key 'laser_registration.offset_m' has 4 elements; "
            "expected a list of exactly 3 doubles, each in [-10, 10] m");
  EXPECT_EQ(laser_key("weights: [1]"),
            "config error: mission.yaml:2:3: key 'laser_registration.weights' has 1 element; "
            "expected a list of 2 to 4 doubles, each in [0, 1]");
  EXPECT_EQ(laser_key("weights: [0, 0, 0, 0, 0]"),
            "config error: mission.yaml:2:3: key 'laser_registration.weights' has 5 elements; "
            "expected a list of 2 to 4 doubles, each in [0, 1]");
  EXPECT_EQ(laser_key("topics: []"),
            "config error: mission.yaml:2:3: key 'laser_registration.topics' has 0 elements; "
            "expected a list of at least 1 strings");
  EXPECT_EQ(laser_key("weights: [0, 1, 1, 0]"), "accepted");
}

// ------------------------------------------------------------------ unknown keys

TEST(ConfigErrors, UnknownKeySuggestsNearest) {
  EXPECT_EQ(laser_key("min_rnge_m: 1"),
            "config error: mission.yaml:2:3: unknown key 'laser_registration.min_rnge_m'; did you "
            "mean 'laser_registration.min_range_m'?");
  EXPECT_EQ(laser_key("rate: 1"),
            "config error: mission.yaml:2:3: unknown key 'laser_registration.rate'; did you mean "
            "'laser_registration.rate_hz'?");
}

TEST(ConfigErrors, UnknownKeyWithNothingCloseListsTheKeys) {
  EXPECT_EQ(laser_key("voxel_leaf: 1"),
            "config error: mission.yaml:2:3: unknown key 'laser_registration.voxel_leaf'; section "
            "'laser_registration' takes: min_range_m, max_iterations, rate_hz, use_imu, frame_id, "
            "compression, offset_m, weights, topics");
  auto none = Config::load_string("idle:\n  x: 1\n")->section("idle", std::span<const ParamSpec>());
  ASSERT_FALSE(none);
  EXPECT_EQ(none.status().to_string(),
            "config error: <string>:2:3: unknown key 'idle.x'; section 'idle' takes no parameters");
}

TEST(ConfigErrors, AllErrorsOfASectionAreReportedInFileOrder) {
  EXPECT_EQ(laser_error("laser_registration:\n"
                        "  min_range_m: 100\n"
                        "  use_imu: true\n"
                        "  compresion: lz4\n"
                        "  max_iterations: -3\n"),
            "config error: mission.yaml:2:3: key 'laser_registration.min_range_m' = 100 is outside "
            "the allowed range [0.05, 30] m\n"
            "mission.yaml:4:3: unknown key 'laser_registration.compresion'; did you mean "
            "'laser_registration.compression'?\n"
            "mission.yaml:5:3: key 'laser_registration.max_iterations' = -3 is outside the allowed "
            "range [1, 100]");
}

// ------------------------------------------------------------------ structure

TEST(ConfigLoad, MalformedYamlGivesFileLineColumn) {
  EXPECT_EQ(load_error("laser_registration:\n  offset_m: [1, 2\n  rate_hz: 3\n"),
            "config error: mission.yaml:3:10: invalid YAML: end of sequence flow not found");
  EXPECT_EQ(load_error("a:\n  b: 1\n c: 2\n"),
            "config error: mission.yaml:3:2: invalid YAML: end of map not found");
  EXPECT_EQ(load_error("a: [1, 2]]\n"),
            "config error: mission.yaml:1:10: invalid YAML: illegal flow end");
  // yaml-cpp 0.7's LoadAll loops forever on these (jbeder/yaml-cpp#1040).
  EXPECT_EQ(load_error(","), "config error: mission.yaml:1:1: invalid YAML: unexpected ','");
  EXPECT_EQ(load_error("m:m:\n%\n , <"),
            "config error: mission.yaml:3:2: invalid YAML: unexpected ','");
  EXPECT_EQ(load_error("a: &x {}\nb: *y\n"),
            "config error: mission.yaml:2:4: invalid YAML: the referenced anchor is not defined");
}

TEST(ConfigLoad, ControlCharactersAndBadUtf8AreRejected) {
  EXPECT_EQ(load_error("laser_registration:\n  min_range_m: 1\x01\n"),
            "config error: mission.yaml:2:17: invalid YAML: control character 0x01 is not allowed "
            "(a config file is UTF-8 text)");
  // This one sends yaml-cpp 0.7 into unbounded allocation if it gets through.
  EXPECT_EQ(load_error(",m:\n\x1a "),
            "config error: mission.yaml:2:1: invalid YAML: control character 0x1a is not allowed "
            "(a config file is UTF-8 text)");
  EXPECT_EQ(load_error("a:\n  b: caf\xc3\xa9 \xff\n"),
            "config error: mission.yaml:2:11: invalid YAML: invalid UTF-8 byte 0xff (a config file "
            "is UTF-8 text)");
  EXPECT_EQ(load_error("a: \xc0\xaf\n"),
            "config error: mission.yaml:1:4: invalid YAML: invalid UTF-8 byte 0xc0 (a config file "
            "is UTF-8 text)");
  EXPECT_EQ(load_error("a: \xe2\x82\n"),
            "config error: mission.yaml:1:4: invalid YAML: invalid UTF-8 byte 0x0a (a config file "
            "is UTF-8 text)");
  // UTF-8 text, a leading byte order mark, tabs in comments and CRLF line ends are fine.
  auto cfg = Config::load_string("\xef\xbb\xbflaser_registration:  # \t\r\n  frame_id: \xce\xbb\xe2\x82\xac\r\n");
  ASSERT_TRUE(cfg) << cfg.status().to_string();
  auto sec = cfg->section(kName, kLaser);
  ASSERT_TRUE(sec) << sec.status().to_string();
  EXPECT_EQ(sec->get_string("frame_id"), "\xce\xbb\xe2\x82\xac");
}

TEST(ConfigLoad, StructureErrors) {
  EXPECT_EQ(load_error("- a\n- b\n"),
            "config error: mission.yaml:1:1: the top level must be a mapping of section names, "
            "got a list");
  EXPECT_EQ(load_error("laser_registration: 5\n"),
            "config error: mission.yaml:1:21: section 'laser_registration' must be a mapping of "
            "key: value, got a scalar");
  EXPECT_EQ(load_error("laser_registration:\n  min_range_m: 1\n  min_range_m: 2\n"),
            "config error: mission.yaml:3:3: key 'laser_registration.min_range_m' is given twice "
            "(first on line 2)");
  EXPECT_EQ(load_error("a: {}\nb: {}\na: {}\n"),
            "config error: mission.yaml:3:1: section name 'a' is given twice (first on line 1)");
  EXPECT_EQ(load_error("a: {}\n---\nb: {}\n"),
            "config error: mission.yaml:2:1: a second YAML document; a config file holds exactly "
            "one");
  EXPECT_EQ(load_error(std::string(kMaxConfigBytes + 1, '#')),
            "config error: mission.yaml: larger than the 4194304-byte limit for a config");
}

TEST(ConfigLoad, NonExistentFileIsNotFound) {
  auto cfg = Config::load_file("/nonexistent/rivermap/mission.yaml");
  ASSERT_FALSE(cfg);
  EXPECT_EQ(cfg.status().code(), ErrorCode::kNotFound);
  EXPECT_EQ(cfg.status().to_string(),
            "not found: config file '/nonexistent/rivermap/mission.yaml' does not exist");
}

TEST(ConfigLoad, FileMessagesNameThePath) {
  const std::filesystem::path path =
      std::filesystem::temp_directory_path() / ("rivermap_config_test_" + std::to_string(::getpid()) + ".yaml");
  {
    std::ofstream out(path);
    out << "laser_registration:\n  min_range_m: 0.2\n  rate_hz: 0\n";
  }
  auto cfg = Config::load_file(path.string());
  std::filesystem::remove(path);
  ASSERT_TRUE(cfg) << cfg.status().to_string();
  EXPECT_EQ(cfg->origin(), path.string());
  auto sec = cfg->section(kName, kLaser);
  ASSERT_FALSE(sec);
  EXPECT_EQ(sec.status().to_string(),
            "config error: " + path.string() +
                ":3:3: key 'laser_registration.rate_hz' = 0 is outside the allowed range [0.1, 400] Hz");
}

TEST(ConfigLoad, DirectoryIsAnIoError) {
  auto cfg = Config::load_file(std::filesystem::temp_directory_path().string());
  ASSERT_FALSE(cfg);
  EXPECT_EQ(cfg.status().code(), ErrorCode::kIo);
}

// ------------------------------------------------------------------ unclaimed

TEST(ConfigUnclaimed, ListsSectionsNobodyAskedFor) {
  auto cfg = Config::load_string(
      "laser_registraton:\n  min_range_m: 1\nlaser_registration: {}\nlogger: {}\ncamera: {}\n",
      "mission.yaml");
  ASSERT_TRUE(cfg);
  EXPECT_EQ(cfg->unclaimed_sections(),
            (std::vector<std::string>{"laser_registraton", "laser_registration", "logger", "camera"}));
  ASSERT_TRUE(cfg->section(kName, kLaser));
  ASSERT_TRUE(cfg->section("camera", std::span<const ParamSpec>()));
  ASSERT_TRUE(cfg->section("not_in_file", kLaser));
  EXPECT_EQ(cfg->unclaimed_sections(), (std::vector<std::string>{"laser_registraton", "logger"}));
  const Status s = cfg->check_unclaimed();
  EXPECT_EQ(s.code(), ErrorCode::kConfig);
  EXPECT_EQ(s.to_string(),
            "config error: mission.yaml:1:1: section 'laser_registraton' is not used by any "
            "module; did you mean 'laser_registration'?\n"
            "mission.yaml:4:1: section 'logger' is not used by any module");
}

TEST(ConfigUnclaimed, FailedSectionIsStillClaimed) {
  auto cfg = Config::load_string("laser_registration: {min_range_m: -5}\n");
  ASSERT_TRUE(cfg);
  EXPECT_FALSE(cfg->section(kName, kLaser));
  EXPECT_TRUE(cfg->unclaimed_sections().empty());
  EXPECT_TRUE(cfg->check_unclaimed().is_ok());
}

// ------------------------------------------------------------------ specs

Status spec_error(const ParamSpec& spec) {
  const std::array<ParamSpec, 1> one{spec};
  Status direct = Config::validate_specs("mod", one);
  auto via_section = Config::empty().section("mod", one);
  EXPECT_EQ(direct.to_string(), via_section.status().to_string());
  return direct;
}

TEST(ConfigSpecs, BadDefaultIsAnInternalError) {
  Status s = spec_error({.key = "min_range_m", .type = T::kDouble, .unit = "m",
                         .default_value = "-1", .min = 0.05, .max = 30});
  EXPECT_EQ(s.code(), ErrorCode::kInternal);
  EXPECT_EQ(s.message(),
            "parameter spec 'mod.min_range_m': default = -1 is outside the allowed range [0.05, 30] m");
  EXPECT_EQ(spec_error({.key = "n", .type = T::kInt, .unit = "1", .default_value = "2.5"}).message(),
            "parameter spec 'mod.n': default = 2.5 is not an integer; expected an integer in "
            "[-inf, inf]");
  EXPECT_EQ(spec_error({.key = "c", .type = T::kEnum, .default_value = "gzip", .choices = "none|lz4"})
                .message(),
            "parameter spec 'mod.c': default = gzip is not one of {none, lz4}");
  EXPECT_EQ(spec_error({.key = "v", .type = T::kDoubleList, .unit = "m", .default_value = "[0, 0]",
                        .min_len = 3, .max_len = 3})
                .message(),
            "parameter spec 'mod.v': default has 2 elements; expected a list of exactly 3 doubles, "
            "each in [-inf, inf] m");
  EXPECT_EQ(spec_error({.key = "v", .type = T::kDoubleList, .unit = "m", .default_value = "[0, 99]",
                        .max = 10})
                .message(),
            "parameter spec 'mod.v': default[1] = 99 is outside the allowed range [-inf, 10] m");
  EXPECT_EQ(spec_error({.key = "x", .type = T::kDouble, .unit = "m", .default_value = "[1, 2"})
                .message(),
            "parameter spec 'mod.x': default '[1, 2' is not valid YAML: end of sequence flow not found");
  EXPECT_EQ(spec_error({.key = "x", .type = T::kDouble, .unit = "m", .default_value = ""}).message(),
            "parameter spec 'mod.x': default has no value; expected a double in [-inf, inf] m");
}

TEST(ConfigSpecs, MalformedSpecsAreInternalErrors) {
  EXPECT_EQ(spec_error({.key = "x", .type = T::kDouble, .unit = "", .default_value = "1"}).message(),
            "parameter spec 'mod.x': numeric parameter needs a unit (\"1\" if dimensionless)");
  EXPECT_EQ(spec_error({.key = "x", .type = T::kDouble, .unit = "m", .default_value = "1", .min = 2,
                        .max = 1})
                .message(),
            "parameter spec 'mod.x': min 2 is greater than max 1");
  EXPECT_EQ(spec_error({.key = "a.b", .type = T::kBool, .default_value = "true"}).message(),
            "parameter spec 'mod.a.b': key is not [A-Za-z0-9_-]+");
  EXPECT_EQ(spec_error({.key = "c", .type = T::kEnum, .default_value = "a"}).message(),
            "parameter spec 'mod.c': enum parameter needs choices");
  EXPECT_EQ(spec_error({.key = "c", .type = T::kEnum, .default_value = "a", .choices = "a||b"})
                .message(),
            "parameter spec 'mod.c': choices 'a||b' have an empty or repeated entry");
  EXPECT_EQ(spec_error({.key = "b", .type = T::kBool, .default_value = "true", .min = 0}).message(),
            "parameter spec 'mod.b': a range only applies to numeric parameters");
  EXPECT_EQ(spec_error({.key = "b", .type = T::kString, .default_value = "x", .max_len = 3}).message(),
            "parameter spec 'mod.b': min_len/max_len only apply to list parameters");
  EXPECT_EQ(spec_error({.key = "", .type = T::kBool, .default_value = "true"}).message(),
            "parameter spec #0 of section 'mod' has an empty key");

  constexpr std::array<ParamSpec, 2> kDup{{
      {.key = "x", .type = T::kBool, .default_value = "true"},
      {.key = "x", .type = T::kBool, .default_value = "false"},
  }};
  const Status dup = Config::validate_specs("mod", kDup);
  EXPECT_EQ(dup.code(), ErrorCode::kInternal);
  EXPECT_EQ(dup.message(), "parameter spec 'mod.x': key declared twice");
  EXPECT_TRUE(Config::validate_specs(kName, kLaser).is_ok());
}

TEST(ConfigSpecs, EmptyStringDefaultIsTheEmptyString) {
  constexpr std::array<ParamSpec, 1> kS{{{.key = "prefix", .type = T::kString, .default_value = ""}}};
  auto sec = Config::empty().section("log", kS);
  ASSERT_TRUE(sec) << sec.status().to_string();
  EXPECT_EQ(sec->get_string("prefix"), "");
}

// ------------------------------------------------------------------ describe

TEST(ConfigDescribe, TableNamesEveryKey) {
  const std::string text = Config::describe(kName, kLaser);
  EXPECT_EQ(text.substr(0, text.find('\n', text.find('\n') + 1) + 1),
            "laser_registration:\n"
            "  key             type      unit  default      allowed                           "
            "description\n");
  for (const ParamSpec& p : kLaser) {
    EXPECT_NE(text.find("\n  " + std::string(p.key) + " "), std::string::npos) << p.key;
    EXPECT_NE(text.find(std::string(p.description)), std::string::npos) << p.key;
  }
  EXPECT_NE(text.find("  min_range_m     double    m     0.1          [0.05, 30]                        "
                      "Points closer than this are dropped\n"),
            std::string::npos)
      << text;
  EXPECT_NE(text.find("  offset_m        double[]  m     [0, 0, 0.5]  length exactly 3, each [-10, 10]  "
                      "Sensor offset x, y, z\n"),
            std::string::npos)
      << text;
  EXPECT_NE(text.find("  use_imu         bool            true         true|false                        "
                      "Deskew with the IMU\n"),
            std::string::npos);
  EXPECT_NE(text.find("  compression     enum            zstd         none|zstd|lz4 "), std::string::npos);
  EXPECT_NE(text.find("  topics          string[]        [points]     length at least 1                 "
                      "Input topics\n"),
            std::string::npos);
  EXPECT_EQ(Config::describe("idle", std::span<const ParamSpec>()),
            "idle:\n  key  type  unit  default  allowed  description\n  (no parameters)\n");
}

// ------------------------------------------------------------------ programmer errors

// The threadsafe style re-executes the test binary for the child; under QEMU
// user mode (an aarch64 build's tests) the kernel cannot run that binary, so
// the child only forks there (the process has no threads of its own here).
class ConfigDeathTest : public ::testing::Test {
 protected:
  void SetUp() override {
#ifdef RIVERMAP_EMULATED
    GTEST_FLAG_SET(death_test_style, "fast");
#else
    GTEST_FLAG_SET(death_test_style, "threadsafe");
#endif
  }
};

TEST_F(ConfigDeathTest, UndeclaredKeyAborts) {
  auto sec = Config::empty().section(kName, kLaser);
  ASSERT_TRUE(sec);
  EXPECT_DEATH((void)sec->get_double("max_range_m"),
               "section 'laser_registration' has no declared parameter 'max_range_m'");
}

TEST_F(ConfigDeathTest, WrongTypeAborts) {
  auto sec = Config::empty().section(kName, kLaser);
  ASSERT_TRUE(sec);
  EXPECT_DEATH((void)sec->get_int("min_range_m"),
               "parameter 'laser_registration.min_range_m' is declared double but was read as int");
}

}  // namespace
}  // namespace rivermap::config

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  return RUN_ALL_TESTS();
}

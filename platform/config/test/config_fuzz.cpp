// libFuzzer target: arbitrary bytes through Config::load_string, section()
// with a spec table of every type, the unclaimed-section report and
// describe(). Besides the sanitizers it checks the API's promises: no
// exception escapes, every accepted value is inside its declared range, and
// every rejection carries a message.
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string_view>

#include "platform/config/config.hpp"

namespace {

using rivermap::config::Config;
using rivermap::config::ParamSpec;
using T = rivermap::config::ParamType;

constexpr std::array<ParamSpec, 8> kSpecs{{
    {.key = "d", .type = T::kDouble, .unit = "m", .default_value = "0.1", .min = 0.05, .max = 30},
    {.key = "n", .type = T::kInt, .unit = "1", .default_value = "3", .min = -5, .max = 100},
    {.key = "b", .type = T::kBool, .default_value = "false"},
    {.key = "s", .type = T::kString, .default_value = "x"},
    {.key = "e", .type = T::kEnum, .default_value = "zstd", .choices = "none|zstd|lz4"},
    {.key = "v", .type = T::kDoubleList, .unit = "m", .default_value = "[0, 0, 0]", .min = -10,
     .max = 10, .min_len = 3, .max_len = 3},
    {.key = "l", .type = T::kStringList, .default_value = "[a]", .min_len = 1, .max_len = 8,
     .choices = "a|b|c"},
    {.key = "f", .type = T::kDouble, .unit = "s", .default_value = ".nan", .min = 0,
     .allow_nonfinite = true},
}};

void check(bool ok) {
  if (!ok) std::abort();
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  auto cfg = Config::load_string(text, "fuzz.yaml");
  if (!cfg) {
    check(!cfg.status().message().empty());
    return 0;
  }
  for (std::string_view name : {"a", "m", "sec"}) {
    auto sec = cfg->section(name, kSpecs);
    if (!sec) {
      check(cfg->section(name, kSpecs).status().message() == sec.status().message());
      check(sec.status().code() == rivermap::ErrorCode::kConfig);
      continue;
    }
    const double d = sec->get_double("d");
    check(d >= 0.05 && d <= 30);
    const auto n = sec->get_int("n");
    check(n >= -5 && n <= 100);
    (void)sec->get_bool("b");
    (void)sec->get_string("s");
    check(sec->get_enum_index("e") < 3);
    const auto v = sec->get_doubles("v");
    check(v.size() == 3);
    for (double x : v) check(std::isfinite(x) && x >= -10 && x <= 10);
    const auto l = sec->get_strings("l");
    check(!l.empty() && l.size() <= 8);
    for (const auto& s : l) check(s == "a" || s == "b" || s == "c");
    const double f = sec->get_double("f");
    check(std::isnan(f) || f >= 0);
  }
  const auto unclaimed = cfg->unclaimed_sections();
  check(cfg->check_unclaimed().is_ok() == unclaimed.empty());
  (void)Config::describe("sec", kSpecs);
  return 0;
}

#include "platform/config/config.hpp"

#include <yaml-cpp/eventhandler.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <set>
#include <sstream>
#include <system_error>
#include <utility>

namespace rivermap::config {

using detail::ParamValue;

struct Config::Impl {
  struct SectionRef {
    std::string name;
    YAML::Mark mark;   // of the section's key
    YAML::Node value;  // a map or null
  };
  std::string origin;
  YAML::Node root;  // keeps the document alive
  std::vector<SectionRef> sections;
  std::mutex mu;  // guards every use of the yaml-cpp nodes and `claimed`
  std::set<std::string, std::less<>> claimed;
};

namespace {

constexpr std::size_t kMaxProblems = 20;
constexpr std::size_t kMaxShown = 60;

// ---------------------------------------------------------------- text helpers

std::string num(double v) {
  if (std::isnan(v)) return "nan";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  char buf[64];
  auto r = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, r.ptr);
}

// User text as it appears in a message: control bytes masked, long text cut.
std::string printable(std::string_view text) {
  std::string out;
  const std::size_t n = std::min(text.size(), kMaxShown);
  out.reserve(n + 3);
  for (std::size_t k = 0; k < n; ++k) {
    const unsigned char c = static_cast<unsigned char>(text[k]);
    out.push_back(c < 0x20 || c == 0x7f ? '?' : static_cast<char>(c));
  }
  if (text.size() > kMaxShown) out += "...";
  return out;
}

bool is_plain(const YAML::Node& node) { return node.Tag() == "?"; }

std::string shown(const YAML::Node& node) {
  if (is_plain(node)) return printable(node.Scalar());
  return "\"" + printable(node.Scalar()) + "\"";
}

std::string where(const std::string& origin, const YAML::Mark& mark) {
  if (mark.is_null() || mark.line < 0 || mark.column < 0) return origin + ": ";
  return origin + ":" + std::to_string(mark.line + 1) + ":" + std::to_string(mark.column + 1) + ": ";
}

bool is_numeric(ParamType t) {
  return t == ParamType::kDouble || t == ParamType::kInt || t == ParamType::kDoubleList;
}
bool is_list(ParamType t) { return t == ParamType::kDoubleList || t == ParamType::kStringList; }

std::string unit_suffix(std::string_view unit) {
  if (unit.empty() || unit == "1") return "";
  return " " + std::string(unit);
}

std::string range_text(const ParamSpec& s) {
  return "[" + num(s.min) + ", " + num(s.max) + "]" + unit_suffix(s.unit);
}

std::vector<std::string_view> split_choices(std::string_view choices) {
  std::vector<std::string_view> out;
  if (choices.empty()) return out;
  std::size_t start = 0;
  while (true) {
    const std::size_t bar = choices.find('|', start);
    if (bar == std::string_view::npos) {
      out.push_back(choices.substr(start));
      return out;
    }
    out.push_back(choices.substr(start, bar - start));
    start = bar + 1;
  }
}

std::string choices_text(std::string_view choices) {
  std::string out = "{";
  bool first = true;
  for (std::string_view c : split_choices(choices)) {
    if (!first) out += ", ";
    out += c;
    first = false;
  }
  return out + "}";
}

std::string length_text(const ParamSpec& s) {
  const bool bounded = s.max_len != kUnboundedLength;
  if (bounded && s.min_len == s.max_len) return "exactly " + std::to_string(s.min_len) + " ";
  if (bounded && s.min_len > 0)
    return std::to_string(s.min_len) + " to " + std::to_string(s.max_len) + " ";
  if (bounded) return "at most " + std::to_string(s.max_len) + " ";
  if (s.min_len > 0) return "at least " + std::to_string(s.min_len) + " ";
  return "";
}

// What a value of this spec must look like, after "expected ".
std::string expected(const ParamSpec& s) {
  switch (s.type) {
    case ParamType::kDouble: return "a double in " + range_text(s);
    case ParamType::kInt: return "an integer in " + range_text(s);
    case ParamType::kBool: return "true or false";
    case ParamType::kString: return "a string";
    case ParamType::kEnum: return "one of " + choices_text(s.choices);
    case ParamType::kDoubleList:
      return "a list of " + length_text(s) + "doubles, each in " + range_text(s);
    case ParamType::kStringList:
      return "a list of " + length_text(s) + "strings" +
             (s.choices.empty() ? std::string() : ", each one of " + choices_text(s.choices));
  }
  return "?";
}

std::size_t edit_distance(std::string_view a, std::string_view b) {
  std::vector<std::size_t> prev(b.size() + 1), cur(b.size() + 1);
  for (std::size_t j = 0; j <= b.size(); ++j) prev[j] = j;
  for (std::size_t i = 1; i <= a.size(); ++i) {
    cur[0] = i;
    for (std::size_t j = 1; j <= b.size(); ++j) {
      const std::size_t sub = prev[j - 1] + (a[i - 1] == b[j - 1] ? 0 : 1);
      cur[j] = std::min({prev[j] + 1, cur[j - 1] + 1, sub});
    }
    std::swap(prev, cur);
  }
  return prev[b.size()];
}

// The candidate closest to `word`, or "" when none is plausibly meant.
std::string_view nearest(std::string_view word, const std::vector<std::string_view>& candidates) {
  if (word.size() > 128) return {};
  std::string_view best;
  std::size_t best_d = std::numeric_limits<std::size_t>::max();
  for (std::string_view c : candidates) {
    std::size_t d = edit_distance(word, c);
    const std::string_view shorter = word.size() < c.size() ? word : c;
    const std::string_view longer = word.size() < c.size() ? c : word;
    const bool prefix = shorter.size() >= 3 && longer.substr(0, shorter.size()) == shorter;
    const bool close = d <= std::max<std::size_t>(2, c.size() / 3);
    if (!prefix && !close) continue;
    if (prefix) d = std::min<std::size_t>(d, 1);
    if (d < best_d) {
      best_d = d;
      best = c;
    }
  }
  return best;
}

bool valid_name(std::string_view key) {
  if (key.empty()) return false;
  return std::all_of(key.begin(), key.end(), [](char c) {
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
           c == '_' || c == '-';
  });
}

// ---------------------------------------------------------------- raw text

std::string hex_byte(unsigned char c) {
  static constexpr char kDigits[] = "0123456789abcdef";
  return std::string("0x") + kDigits[c >> 4] + kDigits[c & 0xf];
}

// A config is UTF-8 made of YAML's printable characters (tab, LF, CR and the
// printable code points). Checked before yaml-cpp sees the text: some control
// bytes send yaml-cpp 0.7 into unbounded allocation (",m:\n\x1a " does).
// Returns "" or the message.
std::string check_text(std::string_view t, const std::string& origin) {
  std::size_t line = 1, col = 1, i = 0;
  auto fail = [&](const std::string& what) {
    return origin + ":" + std::to_string(line) + ":" + std::to_string(col) + ": invalid YAML: " + what +
           " (a config file is UTF-8 text)";
  };
  while (i < t.size()) {
    const auto c = static_cast<unsigned char>(t[i]);
    if (c < 0x80) {
      if (c == '\n') {
        ++line;
        col = 1;
      } else if ((c < 0x20 && c != '\t' && c != '\r') || c == 0x7f) {
        return fail("control character " + hex_byte(c) + " is not allowed");
      } else {
        ++col;
      }
      ++i;
      continue;
    }
    std::size_t len = 0;
    char32_t cp = 0;
    unsigned char lo = 0x80, hi = 0xbf;  // allowed range of the second byte
    if (c >= 0xc2 && c <= 0xdf) {
      len = 2;
      cp = c & 0x1f;
    } else if (c >= 0xe0 && c <= 0xef) {
      len = 3;
      cp = c & 0x0f;
      if (c == 0xe0) lo = 0xa0;  // overlong
      if (c == 0xed) hi = 0x9f;  // surrogates
    } else if (c >= 0xf0 && c <= 0xf4) {
      len = 4;
      cp = c & 0x07;
      if (c == 0xf0) lo = 0x90;  // overlong
      if (c == 0xf4) hi = 0x8f;  // above U+10FFFF
    } else {
      return fail("invalid UTF-8 byte " + hex_byte(c));
    }
    if (i + len > t.size()) return fail("truncated UTF-8 sequence");
    for (std::size_t k = 1; k < len; ++k) {
      const auto b = static_cast<unsigned char>(t[i + k]);
      const unsigned char min = k == 1 ? lo : 0x80, max = k == 1 ? hi : 0xbf;
      if (b < min || b > max) return fail("invalid UTF-8 byte " + hex_byte(b));
      cp = (cp << 6) | (b & 0x3f);
    }
    if (cp >= 0x80 && cp <= 0x9f && cp != 0x85)
      return fail("control character U+00" + hex_byte(static_cast<unsigned char>(cp)).substr(2) +
                  " is not allowed");
    if (cp == 0xfffe || cp == 0xffff) return fail("non-character in text");
    if (cp == 0xfeff && i != 0) return fail("byte order mark inside the text");
    i += len;
    ++col;
  }
  return {};
}

// ---------------------------------------------------------------- documents

// Records where each document starts; ignores the content. Used to count the
// documents of a stream without building nodes.
class DocumentCounter final : public YAML::EventHandler {
 public:
  void OnDocumentStart(const YAML::Mark& mark) override { starts.push_back(mark); }
  void OnDocumentEnd() override {}
  void OnNull(const YAML::Mark&, YAML::anchor_t) override {}
  void OnAlias(const YAML::Mark&, YAML::anchor_t) override {}
  void OnScalar(const YAML::Mark&, const std::string&, YAML::anchor_t, const std::string&) override {}
  void OnSequenceStart(const YAML::Mark&, const std::string&, YAML::anchor_t,
                       YAML::EmitterStyle::value) override {}
  void OnSequenceEnd() override {}
  void OnMapStart(const YAML::Mark&, const std::string&, YAML::anchor_t,
                  YAML::EmitterStyle::value) override {}
  void OnMapEnd() override {}

  std::vector<YAML::Mark> starts;
};

// ---------------------------------------------------------------- scalars

enum class Parse { kOk, kSyntax, kOverflow };

bool is_digit(char c) { return c >= '0' && c <= '9'; }

// YAML 1.2 core schema integers: [-+]?[0-9]+ | 0o[0-7]+ | 0x[0-9a-fA-F]+
Parse parse_int(std::string_view t, std::int64_t& out) {
  constexpr auto kMax = static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max());
  if (t.size() > 2 && t[0] == '0' && (t[1] == 'x' || t[1] == 'o')) {
    const int base = t[1] == 'x' ? 16 : 8;
    const std::string_view d = t.substr(2);
    for (char c : d) {
      const bool ok = base == 16 ? (is_digit(c) || (c >= 'a' && c <= 'f') || (c >= 'A' && c <= 'F'))
                                 : (c >= '0' && c <= '7');
      if (!ok) return Parse::kSyntax;
    }
    std::uint64_t u = 0;
    const auto r = std::from_chars(d.data(), d.data() + d.size(), u, base);
    if (r.ec == std::errc::result_out_of_range || u > kMax) return Parse::kOverflow;
    if (r.ec != std::errc() || r.ptr != d.data() + d.size()) return Parse::kSyntax;
    out = static_cast<std::int64_t>(u);
    return Parse::kOk;
  }
  bool neg = false;
  std::string_view d = t;
  if (!d.empty() && (d[0] == '+' || d[0] == '-')) {
    neg = d[0] == '-';
    d.remove_prefix(1);
  }
  if (d.empty() || !std::all_of(d.begin(), d.end(), is_digit)) return Parse::kSyntax;
  std::uint64_t u = 0;
  const auto r = std::from_chars(d.data(), d.data() + d.size(), u, 10);
  if (r.ec == std::errc::result_out_of_range) return Parse::kOverflow;
  if (r.ec != std::errc() || r.ptr != d.data() + d.size()) return Parse::kSyntax;
  if (neg) {
    if (u > kMax + 1) return Parse::kOverflow;
    out = u == kMax + 1 ? std::numeric_limits<std::int64_t>::min() : -static_cast<std::int64_t>(u);
  } else {
    if (u > kMax) return Parse::kOverflow;
    out = static_cast<std::int64_t>(u);
  }
  return Parse::kOk;
}

// YAML 1.2 core schema floats:
//   [-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)? | [-+]?\.(inf|Inf|INF) | \.(nan|NaN|NAN)
Parse parse_float(std::string_view t, double& out) {
  bool neg = false;
  bool signed_text = false;
  std::string_view r = t;
  if (!r.empty() && (r[0] == '+' || r[0] == '-')) {
    neg = r[0] == '-';
    signed_text = true;
    r.remove_prefix(1);
  }
  if (r == ".inf" || r == ".Inf" || r == ".INF") {
    out = neg ? -kInf : kInf;
    return Parse::kOk;
  }
  if (!signed_text && (r == ".nan" || r == ".NaN" || r == ".NAN")) {
    out = std::numeric_limits<double>::quiet_NaN();
    return Parse::kOk;
  }
  std::size_t i = 0, mantissa_digits = 0;
  while (i < r.size() && is_digit(r[i])) ++i, ++mantissa_digits;
  if (i < r.size() && r[i] == '.') {
    ++i;
    while (i < r.size() && is_digit(r[i])) ++i, ++mantissa_digits;
  }
  if (mantissa_digits == 0) return Parse::kSyntax;
  if (i < r.size() && (r[i] == 'e' || r[i] == 'E')) {
    ++i;
    if (i < r.size() && (r[i] == '+' || r[i] == '-')) ++i;
    std::size_t exp_digits = 0;
    while (i < r.size() && is_digit(r[i])) ++i, ++exp_digits;
    if (exp_digits == 0) return Parse::kSyntax;
  }
  if (i != r.size()) return Parse::kSyntax;
  double v = 0.0;
  const auto res = std::from_chars(r.data(), r.data() + r.size(), v, std::chars_format::general);
  if (res.ec == std::errc::result_out_of_range) return Parse::kOverflow;
  if (res.ec != std::errc() || res.ptr != r.data() + r.size()) return Parse::kSyntax;
  if (std::isinf(v)) return Parse::kOverflow;
  out = neg ? -v : v;
  return Parse::kOk;
}

// ---------------------------------------------------------------- values

struct Problem {
  YAML::Mark mark;
  std::string text;
};

// Who a message is about: "key 'a.b'" for file values, "default" for specs.
struct Subject {
  std::string whole;
  std::string elem_open;
  std::string elem_close;
  std::string element(std::size_t k) const { return elem_open + std::to_string(k) + elem_close; }
};

class Checker {
 public:
  explicit Checker(std::vector<Problem>& problems) : problems_(problems) {}

  // Fills `out` from `node` per `spec`; returns false after recording problems.
  bool value(const ParamSpec& spec, const YAML::Node& node, const Subject& who,
             const YAML::Mark& mark, ParamValue& out) {
    switch (spec.type) {
      case ParamType::kDouble:
        return scalar_node(spec, node, who, mark) && to_double(spec, node, who.whole, mark, out.d);
      case ParamType::kInt:
        return scalar_node(spec, node, who, mark) && to_int(spec, node, who.whole, mark, out.i);
      case ParamType::kBool:
        return scalar_node(spec, node, who, mark) && to_bool(spec, node, who.whole, mark, out.b);
      case ParamType::kString:
        if (!scalar_node(spec, node, who, mark)) return false;
        out.s = node.Scalar();
        return true;
      case ParamType::kEnum:
        return scalar_node(spec, node, who, mark) &&
               to_choice(spec, node, who.whole, mark, expected(spec), out.s, &out.index);
      case ParamType::kDoubleList:
      case ParamType::kStringList:
        return list(spec, node, who, mark, out);
    }
    return false;
  }

 private:
  void add(const YAML::Mark& mark, std::string text) {
    problems_.push_back(Problem{mark, std::move(text)});
  }

  static YAML::Mark best_mark(const YAML::Node& node, const YAML::Mark& fallback) {
    const YAML::Mark m = node.Mark();
    return m.is_null() ? fallback : m;
  }

  // Null and non-scalar values are wrong for every scalar type.
  bool scalar_node(const ParamSpec& spec, const YAML::Node& node, const Subject& who,
                   const YAML::Mark& mark) {
    return scalar_node_as(expected(spec), node, who.whole, mark);
  }
  bool scalar_node_as(const std::string& want, const YAML::Node& node, const std::string& who,
                      const YAML::Mark& mark) {
    switch (node.Type()) {
      case YAML::NodeType::Scalar: return true;
      case YAML::NodeType::Sequence:
        add(mark, who + " is a list; expected " + want);
        return false;
      case YAML::NodeType::Map:
        add(mark, who + " is a mapping; expected " + want);
        return false;
      case YAML::NodeType::Null:
      case YAML::NodeType::Undefined: break;
    }
    add(mark, who + " has no value; expected " + want);
    return false;
  }

  bool in_range(const ParamSpec& spec, double v, const YAML::Node& node, const std::string& who,
                const YAML::Mark& mark) {
    if (std::isnan(v) || (v >= spec.min && v <= spec.max)) return true;
    add(mark, who + " = " + shown(node) + " is outside the allowed range " + range_text(spec));
    return false;
  }

  bool to_double(const ParamSpec& spec, const YAML::Node& node, const std::string& who,
                 const YAML::Mark& mark, double& out) {
    const std::string want = "a double in " + range_text(spec);
    const std::string& text = node.Scalar();
    Parse p = Parse::kSyntax;
    if (is_plain(node)) {
      std::int64_t i = 0;
      p = parse_int(text, i);
      if (p == Parse::kOk) {
        out = static_cast<double>(i);
      } else {
        p = parse_float(text, out);
      }
    }
    if (p == Parse::kSyntax) {
      add(mark, who + " = " + shown(node) + " is not a number; expected " + want);
      return false;
    }
    if (p == Parse::kOverflow) {
      add(mark, who + " = " + shown(node) + " cannot be represented as a double; expected " + want);
      return false;
    }
    if (!std::isfinite(out) && !spec.allow_nonfinite) {
      add(mark, who + " = " + shown(node) + " is not finite; expected " + want);
      return false;
    }
    return in_range(spec, out, node, who, mark);
  }

  bool to_int(const ParamSpec& spec, const YAML::Node& node, const std::string& who,
              const YAML::Mark& mark, std::int64_t& out) {
    const std::string want = "an integer in " + range_text(spec);
    const Parse p = is_plain(node) ? parse_int(node.Scalar(), out) : Parse::kSyntax;
    if (p == Parse::kSyntax) {
      add(mark, who + " = " + shown(node) + " is not an integer; expected " + want);
      return false;
    }
    if (p == Parse::kOverflow) {
      add(mark, who + " = " + shown(node) + " does not fit in a 64-bit integer; expected " + want);
      return false;
    }
    return in_range(spec, static_cast<double>(out), node, who, mark);
  }

  bool to_bool(const ParamSpec&, const YAML::Node& node, const std::string& who,
               const YAML::Mark& mark, bool& out) {
    const std::string& t = node.Scalar();
    if (is_plain(node)) {
      if (t == "true" || t == "True" || t == "TRUE") {
        out = true;
        return true;
      }
      if (t == "false" || t == "False" || t == "FALSE") {
        out = false;
        return true;
      }
    }
    add(mark, who + " = " + shown(node) + " is not a boolean; expected true or false");
    return false;
  }

  bool to_choice(const ParamSpec& spec, const YAML::Node& node, const std::string& who,
                 const YAML::Mark& mark, const std::string& want, std::string& out,
                 std::size_t* index) {
    const std::string& t = node.Scalar();
    const auto choices = split_choices(spec.choices);
    for (std::size_t k = 0; k < choices.size(); ++k) {
      if (choices[k] == t) {
        out = t;
        if (index != nullptr) *index = k;
        return true;
      }
    }
    add(mark, who + " = " + shown(node) + " is not " + want);
    return false;
  }

  bool list(const ParamSpec& spec, const YAML::Node& node, const Subject& who,
            const YAML::Mark& mark, ParamValue& out) {
    const std::string want = expected(spec);
    if (node.Type() == YAML::NodeType::Scalar) {
      add(mark, who.whole + " = " + shown(node) + " is not a list; expected " + want);
      return false;
    }
    if (node.Type() != YAML::NodeType::Sequence) return scalar_node_as(want, node, who.whole, mark);
    const std::size_t n = node.size();
    if (n < spec.min_len || n > spec.max_len) {
      add(mark, who.whole + " has " + std::to_string(n) + (n == 1 ? " element" : " elements") +
                    "; expected " + want);
      return false;
    }
    bool ok = true;
    std::size_t k = 0;
    const std::string elem_want = spec.type == ParamType::kDoubleList ? "a double in " + range_text(spec)
                                  : spec.choices.empty()             ? "a string"
                                                                     : "one of " + choices_text(spec.choices);
    for (const YAML::Node& e : node) {
      const std::string elem = who.element(k++);
      const YAML::Mark em = best_mark(e, mark);
      if (!scalar_node_as(elem_want, e, elem, em)) {
        ok = false;
      } else if (spec.type == ParamType::kDoubleList) {
        double v = 0.0;
        if (to_double(spec, e, elem, em, v)) {
          out.doubles.push_back(v);
        } else {
          ok = false;
        }
      } else if (spec.choices.empty()) {
        out.strings.push_back(e.Scalar());
      } else {
        std::string s;
        if (to_choice(spec, e, elem, em, elem_want, s, nullptr)) {
          out.strings.push_back(std::move(s));
        } else {
          ok = false;
        }
      }
      if (problems_.size() > kMaxProblems) return false;
    }
    return ok;
  }

  std::vector<Problem>& problems_;
};

ParamValue blank(const ParamSpec& spec) {
  ParamValue v;
  v.key = std::string(spec.key);
  v.type = spec.type;
  return v;
}

// Validates a spec table; on success fills `defaults` (same order as specs).
Status check_specs(std::string_view section, std::span<const ParamSpec> specs,
                   std::vector<ParamValue>* defaults) {
  if (!valid_name(section))
    return Status(ErrorCode::kInternal,
                  "parameter spec section name '" + std::string(section) + "' is not [A-Za-z0-9_-]+");
  std::set<std::string_view> seen;
  for (std::size_t n = 0; n < specs.size(); ++n) {
    const ParamSpec& s = specs[n];
    if (s.key.empty())
      return Status(ErrorCode::kInternal, "parameter spec #" + std::to_string(n) + " of section '" +
                                              std::string(section) + "' has an empty key");
    const std::string p =
        "parameter spec '" + std::string(section) + "." + printable(s.key) + "': ";
    auto bad = [&](const std::string& what) { return Status(ErrorCode::kInternal, p + what); };
    if (!valid_name(s.key)) return bad("key is not [A-Za-z0-9_-]+");
    if (!seen.insert(s.key).second) return bad("key declared twice");
    if (std::isnan(s.min) || std::isnan(s.max)) return bad("min/max must not be NaN");
    if (s.min > s.max) return bad("min " + num(s.min) + " is greater than max " + num(s.max));
    if (is_numeric(s.type)) {
      if (s.unit.empty()) return bad("numeric parameter needs a unit (\"1\" if dimensionless)");
    } else if (s.min != -kInf || s.max != kInf) {
      return bad("a range only applies to numeric parameters");
    }
    if (s.allow_nonfinite && s.type != ParamType::kDouble && s.type != ParamType::kDoubleList)
      return bad("allow_nonfinite only applies to double parameters");
    if (is_list(s.type)) {
      if (s.min_len > s.max_len)
        return bad("min_len " + std::to_string(s.min_len) + " is greater than max_len " +
                   std::to_string(s.max_len));
    } else if (s.min_len != 0 || s.max_len != kUnboundedLength) {
      return bad("min_len/max_len only apply to list parameters");
    }
    if (s.type == ParamType::kEnum && s.choices.empty()) return bad("enum parameter needs choices");
    if (!s.choices.empty()) {
      if (s.type != ParamType::kEnum && s.type != ParamType::kStringList)
        return bad("choices only apply to enum and string list parameters");
      std::set<std::string_view> unique;
      for (std::string_view c : split_choices(s.choices)) {
        if (c.empty() || !unique.insert(c).second)
          return bad("choices '" + printable(s.choices) + "' have an empty or repeated entry");
      }
    }
    // The default must pass exactly the checks a file value passes.
    ParamValue v = blank(s);
    if (s.type == ParamType::kString && s.default_value.empty()) {
      v.s.clear();
    } else {
      YAML::Node node;
      try {
        node = YAML::Load(std::string(s.default_value));
      } catch (const YAML::Exception& e) {
        return bad("default '" + printable(s.default_value) + "' is not valid YAML: " + e.msg);
      }
      std::vector<Problem> problems;
      Checker checker(problems);
      const Subject who{"default", "default[", "]"};
      if (!checker.value(s, node, who, YAML::Mark::null_mark(), v))
        return bad(problems.empty() ? std::string("default is invalid") : problems.front().text);
    }
    if (defaults != nullptr) defaults->push_back(std::move(v));
  }
  return Status::ok();
}

std::string join_problems(const std::string& origin, const std::vector<Problem>& problems) {
  std::string msg;
  const std::size_t shown_count = std::min(problems.size(), kMaxProblems);
  for (std::size_t k = 0; k < shown_count; ++k) {
    if (k > 0) msg += "\n";
    msg += where(origin, problems[k].mark) + problems[k].text;
  }
  if (problems.size() > kMaxProblems) msg += "\n" + origin + ": (further errors not shown)";
  return msg;
}

const char* node_kind(const YAML::Node& node) {
  switch (node.Type()) {
    case YAML::NodeType::Scalar: return "a scalar";
    case YAML::NodeType::Sequence: return "a list";
    case YAML::NodeType::Map: return "a mapping";
    case YAML::NodeType::Null:
    case YAML::NodeType::Undefined: break;
  }
  return "nothing";
}

// Structural checks of one mapping's keys: scalar, non-empty, unique.
void check_keys(const YAML::Node& map, const std::string& prefix, const char* what,
                std::vector<Problem>& problems) {
  std::map<std::string, YAML::Mark, std::less<>> seen;
  for (auto it = map.begin(); it != map.end(); ++it) {
    if (problems.size() > kMaxProblems) return;
    const YAML::Node key = it->first;
    const YAML::Mark mark = key.Mark();
    if (key.Type() != YAML::NodeType::Scalar || key.Scalar().empty()) {
      problems.push_back({mark, std::string(what) + (prefix.empty() ? "" : " in '" + prefix + "'") +
                                    " must be a non-empty scalar, got " + node_kind(key)});
      continue;
    }
    const std::string& name = key.Scalar();
    const auto dup = seen.find(name);
    if (dup != seen.end()) {
      problems.push_back({mark, std::string(what) + " '" + prefix + printable(name) +
                                    "' is given twice (first on line " +
                                    std::to_string(dup->second.line + 1) + ")"});
      continue;
    }
    seen.emplace(name, mark);
  }
}

[[noreturn]] void die(const std::string& msg) {
  std::fprintf(stderr, "rivermap::config: %s\n", msg.c_str());
  std::fflush(stderr);
  std::abort();
}

}  // namespace

std::string_view param_type_name(ParamType type) {
  switch (type) {
    case ParamType::kDouble: return "double";
    case ParamType::kInt: return "int";
    case ParamType::kBool: return "bool";
    case ParamType::kString: return "string";
    case ParamType::kEnum: return "enum";
    case ParamType::kDoubleList: return "double[]";
    case ParamType::kStringList: return "string[]";
  }
  return "?";
}

// ---------------------------------------------------------------- Section

const ParamValue& Section::entry(std::string_view key, ParamType type, ParamType alt) const {
  const auto it = std::lower_bound(entries_.begin(), entries_.end(), key,
                                   [](const ParamValue& e, std::string_view k) { return e.key < k; });
  if (it == entries_.end() || it->key != key)
    die("section '" + name_ + "' has no declared parameter '" + std::string(key) + "'");
  if (it->type != type && it->type != alt)
    die("parameter '" + name_ + "." + it->key + "' is declared " +
        std::string(param_type_name(it->type)) + " but was read as " +
        std::string(param_type_name(type)));
  return *it;
}

double Section::get_double(std::string_view key) const {
  return entry(key, ParamType::kDouble, ParamType::kDouble).d;
}
std::int64_t Section::get_int(std::string_view key) const {
  return entry(key, ParamType::kInt, ParamType::kInt).i;
}
bool Section::get_bool(std::string_view key) const {
  return entry(key, ParamType::kBool, ParamType::kBool).b;
}
const std::string& Section::get_string(std::string_view key) const {
  return entry(key, ParamType::kString, ParamType::kEnum).s;
}
std::size_t Section::get_enum_index(std::string_view key) const {
  return entry(key, ParamType::kEnum, ParamType::kEnum).index;
}
std::span<const double> Section::get_doubles(std::string_view key) const {
  return entry(key, ParamType::kDoubleList, ParamType::kDoubleList).doubles;
}
std::span<const std::string> Section::get_strings(std::string_view key) const {
  return entry(key, ParamType::kStringList, ParamType::kStringList).strings;
}
bool Section::is_set(std::string_view key) const {
  const auto it = std::lower_bound(entries_.begin(), entries_.end(), key,
                                   [](const ParamValue& e, std::string_view k) { return e.key < k; });
  if (it == entries_.end() || it->key != key)
    die("section '" + name_ + "' has no declared parameter '" + std::string(key) + "'");
  return it->from_file;
}

// ---------------------------------------------------------------- Config

Config Config::empty() {
  auto impl = std::make_shared<Impl>();
  impl->origin = "<empty>";
  return Config(std::move(impl));
}

const std::string& Config::origin() const { return impl_->origin; }

Result<Config> Config::load_file(const std::string& path) {
  try {
    std::error_code ec;
    const auto st = std::filesystem::status(path, ec);
    if (st.type() == std::filesystem::file_type::not_found)
      return Status(ErrorCode::kNotFound, "config file '" + path + "' does not exist");
    if (ec) return Status(ErrorCode::kIo, "cannot read config file '" + path + "': " + ec.message());
    if (st.type() == std::filesystem::file_type::directory)
      return Status(ErrorCode::kIo, "config file '" + path + "' is a directory");
    std::ifstream in(path, std::ios::binary);
    if (!in) return Status(ErrorCode::kIo, "cannot open config file '" + path + "'");
    std::string text;
    char buf[65536];
    while (in) {
      in.read(buf, sizeof buf);
      text.append(buf, static_cast<std::size_t>(in.gcount()));
      if (text.size() > kMaxConfigBytes) break;
    }
    if (in.bad()) return Status(ErrorCode::kIo, "error reading config file '" + path + "'");
    return load_string(text, path);
  } catch (const std::exception& e) {
    return Status(ErrorCode::kIo, "cannot read config file '" + path + "': " + e.what());
  }
}

Result<Config> Config::load_string(std::string_view yaml, std::string_view origin_view) {
  const std::string origin(origin_view);
  try {
    if (yaml.size() > kMaxConfigBytes)
      return Status(ErrorCode::kConfig, origin + ": larger than the " +
                                            std::to_string(kMaxConfigBytes) + "-byte limit for a config");
    if (std::string bad = check_text(yaml, origin); !bad.empty())
      return Status(ErrorCode::kConfig, std::move(bad));
    auto impl = std::make_shared<Impl>();
    impl->origin = origin;
    // yaml-cpp 0.7's LoadAll never returns on some malformed input (a lone
    // ",": the parser reports an empty document without consuming the token,
    // forever; jbeder/yaml-cpp#1040). So count documents with the event
    // parser, at most three, and treat a document that starts where the
    // previous one started as the syntax error it is.
    YAML::Node root;
    try {
      std::istringstream stream{std::string(yaml)};
      YAML::Parser parser(stream);
      DocumentCounter counter;
      while (counter.starts.size() < 3 && parser.HandleNextDocument(counter)) {
      }
      for (std::size_t k = 1; k < counter.starts.size(); ++k) {
        const YAML::Mark& stuck = counter.starts[k];
        if (stuck.pos > counter.starts[k - 1].pos) continue;
        const auto at = static_cast<std::size_t>(stuck.pos);
        const std::string what =
            at < yaml.size() ? "'" + printable(yaml.substr(at, 1)) + "'" : "end of input";
        return Status(ErrorCode::kConfig, where(origin, stuck) + "invalid YAML: unexpected " + what);
      }
      if (counter.starts.size() > 1) {
        const YAML::Mark& second = counter.starts[1];
        return Status(ErrorCode::kConfig, where(origin, second) +
                                              "a second YAML document; a config file holds exactly one");
      }
      if (counter.starts.empty()) return Config(std::move(impl));
      root = YAML::Load(std::string(yaml));
    } catch (const YAML::Exception& e) {
      return Status(ErrorCode::kConfig, where(origin, e.mark) + "invalid YAML: " + e.msg);
    }
    if (root.IsNull()) return Config(std::move(impl));
    if (!root.IsMap())
      return Status(ErrorCode::kConfig, where(origin, root.Mark()) +
                                            "the top level must be a mapping of section names, got " +
                                            node_kind(root));
    std::vector<Problem> problems;
    check_keys(root, "", "section name", problems);
    if (problems.empty()) {
      for (auto it = root.begin(); it != root.end(); ++it) {
        const std::string& name = it->first.Scalar();
        const YAML::Node value = it->second;
        if (!value.IsMap() && !value.IsNull()) {
          const YAML::Mark m = value.Mark().is_null() ? it->first.Mark() : value.Mark();
          problems.push_back({m, "section '" + printable(name) +
                                     "' must be a mapping of key: value, got " + node_kind(value)});
        } else if (value.IsMap()) {
          check_keys(value, printable(name) + ".", "key", problems);
        }
        if (problems.size() > kMaxProblems) break;
        impl->sections.push_back({name, it->first.Mark(), value});
      }
    }
    if (!problems.empty()) return Status(ErrorCode::kConfig, join_problems(origin, problems));
    impl->root = root;
    return Config(std::move(impl));
  } catch (const YAML::Exception& e) {
    return Status(ErrorCode::kConfig, where(origin, e.mark) + "invalid YAML: " + e.msg);
  } catch (const std::exception& e) {
    return Status(ErrorCode::kInternal, origin + ": loading the config failed: " + e.what());
  }
}

Status Config::validate_specs(std::string_view section, std::span<const ParamSpec> specs) {
  try {
    return check_specs(section, specs, nullptr);
  } catch (const std::exception& e) {
    return Status(ErrorCode::kInternal, std::string("validating parameter specs failed: ") + e.what());
  }
}

Result<Section> Config::section(std::string_view name, std::span<const ParamSpec> specs) const {
  try {
    std::vector<ParamValue> values;
    values.reserve(specs.size());
    if (Status s = check_specs(name, specs, &values); !s) return s;

    std::lock_guard<std::mutex> lock(impl_->mu);
    impl_->claimed.emplace(name);
    const Impl::SectionRef* ref = nullptr;
    for (const auto& r : impl_->sections) {
      if (r.name == name) {
        ref = &r;
        break;
      }
    }
    std::vector<Problem> problems;
    if (ref != nullptr && ref->value.IsMap()) {
      Checker checker(problems);
      const std::string prefix = std::string(name) + ".";
      for (auto it = ref->value.begin(); it != ref->value.end(); ++it) {
        if (problems.size() > kMaxProblems) break;
        const std::string& key = it->first.Scalar();
        const YAML::Mark mark = it->first.Mark();
        std::size_t k = 0;
        while (k < specs.size() && specs[k].key != key) ++k;
        if (k == specs.size()) {
          std::string text = "unknown key '" + prefix + printable(key) + "'";
          std::vector<std::string_view> keys;
          for (const ParamSpec& s : specs) keys.push_back(s.key);
          const std::string_view near = nearest(key, keys);
          if (!near.empty()) {
            text += "; did you mean '" + prefix + std::string(near) + "'?";
          } else if (keys.empty()) {
            text += "; section '" + std::string(name) + "' takes no parameters";
          } else {
            text += "; section '" + std::string(name) + "' takes: ";
            for (std::size_t j = 0; j < keys.size(); ++j) text += (j ? ", " : "") + std::string(keys[j]);
          }
          problems.push_back({mark, std::move(text)});
          continue;
        }
        const std::string whole = "key '" + prefix + key + "'";
        const Subject who{whole, "key '" + prefix + key + "[", "]'"};
        ParamValue v = blank(specs[k]);
        if (checker.value(specs[k], it->second, who, mark, v)) {
          v.from_file = true;
          values[k] = std::move(v);
        }
      }
    }
    if (!problems.empty())
      return Status(ErrorCode::kConfig, join_problems(impl_->origin, problems));
    Section out;
    out.name_ = std::string(name);
    out.entries_ = std::move(values);
    std::sort(out.entries_.begin(), out.entries_.end(),
              [](const ParamValue& a, const ParamValue& b) { return a.key < b.key; });
    return out;
  } catch (const YAML::Exception& e) {
    return Status(ErrorCode::kConfig, where(impl_->origin, e.mark) + "invalid YAML: " + e.msg);
  } catch (const std::exception& e) {
    return Status(ErrorCode::kInternal, "reading section '" + std::string(name) + "' failed: " + e.what());
  }
}

std::vector<std::string> Config::sections() const {
  std::lock_guard<std::mutex> lock(impl_->mu);
  std::vector<std::string> out;
  for (const auto& r : impl_->sections) out.push_back(r.name);
  return out;
}

std::vector<std::string> Config::unclaimed_sections() const {
  std::lock_guard<std::mutex> lock(impl_->mu);
  std::vector<std::string> out;
  for (const auto& r : impl_->sections)
    if (impl_->claimed.find(r.name) == impl_->claimed.end()) out.push_back(r.name);
  return out;
}

Status Config::check_unclaimed() const {
  try {
    std::lock_guard<std::mutex> lock(impl_->mu);
    std::vector<std::string_view> claimed(impl_->claimed.begin(), impl_->claimed.end());
    std::vector<Problem> problems;
    for (const auto& r : impl_->sections) {
      if (impl_->claimed.find(r.name) != impl_->claimed.end()) continue;
      std::string text = "section '" + printable(r.name) + "' is not used by any module";
      const std::string_view near = nearest(r.name, claimed);
      if (!near.empty()) text += "; did you mean '" + std::string(near) + "'?";
      problems.push_back({r.mark, std::move(text)});
    }
    if (problems.empty()) return Status::ok();
    return Status(ErrorCode::kConfig, join_problems(impl_->origin, problems));
  } catch (const std::exception& e) {
    return Status(ErrorCode::kInternal, std::string("checking unclaimed sections failed: ") + e.what());
  }
}

std::string Config::describe(std::string_view section, std::span<const ParamSpec> specs) {
  std::vector<std::array<std::string, 6>> rows;
  rows.push_back({"key", "type", "unit", "default", "allowed", "description"});
  for (const ParamSpec& s : specs) {
    std::string allowed;
    switch (s.type) {
      case ParamType::kDouble:
      case ParamType::kInt: allowed = "[" + num(s.min) + ", " + num(s.max) + "]"; break;
      case ParamType::kBool: allowed = "true|false"; break;
      case ParamType::kString: allowed = "any"; break;
      case ParamType::kEnum: allowed = std::string(s.choices); break;
      case ParamType::kDoubleList:
      case ParamType::kStringList: {
        std::string len = length_text(s);
        if (!len.empty()) len.pop_back();
        allowed = len.empty() ? "any length" : "length " + len;
        if (s.type == ParamType::kDoubleList) {
          allowed += ", each [" + num(s.min) + ", " + num(s.max) + "]";
        } else if (!s.choices.empty()) {
          allowed += ", each " + std::string(s.choices);
        }
        break;
      }
    }
    if (s.allow_nonfinite) allowed += ", nan/inf allowed";
    rows.push_back({std::string(s.key), std::string(param_type_name(s.type)), std::string(s.unit),
                    s.default_value.empty() ? std::string("\"\"") : std::string(s.default_value),
                    std::move(allowed), std::string(s.description)});
  }
  std::array<std::size_t, 6> width{};
  for (const auto& row : rows)
    for (std::size_t c = 0; c < row.size(); ++c) width[c] = std::max(width[c], row[c].size());
  std::string out = std::string(section) + ":\n";
  for (const auto& row : rows) {
    std::string line = "  ";
    for (std::size_t c = 0; c < row.size(); ++c) {
      line += row[c];
      if (c + 1 < row.size()) line += std::string(width[c] - row[c].size() + 2, ' ');
    }
    while (!line.empty() && line.back() == ' ') line.pop_back();
    out += line + "\n";
  }
  if (specs.empty()) out += "  (no parameters)\n";
  return out;
}

}  // namespace rivermap::config

// x4 quadrature decoder for the sweep motor's encoder (A/B lines + index).
// Pure: it sees edges (channel, new level, mission time) and answers
// questions; no clock, no I/O, no allocation after construction.
//
// Counting. The state (A, B) goes 00 -> 10 -> 11 -> 01 -> 00 when turning
// forward (A leads B); each step is +1 count forward, -1 backward
// (invert_direction swaps the sense). `position` is the total count since
// reset(); `count` is the count since the last index, as msg::EncoderAngle
// carries it (negative when turning backward past the index).
//
// Geometry. State k (count k) spans [k, k+1) in counts: the edge that enters
// k moving forward lies at k, the edge that enters k moving backward at k+1.
// The angle of a reading is that of its count, 2pi * (count mod cpr) / cpr,
// in [0, 2pi) (as tools/sim quantizes it); angle_at(t) is continuous.
//
// Index. The index edge is the rising one when turning forward (or before
// any step), the falling one when turning backward, so both directions zero
// at the same place: count 0 is the state in which that edge fires. The
// first one sets indexed; every one increments revolutions and re-zeroes
// the count. At each later index the count should be a multiple of cpr
// (cpr forward, -cpr backward, 0 after a reversal through the index); the
// distance to the nearest multiple is the index error, and an error above
// index_tolerance_counts is counted. An index pulse gated onto one
// quadrature state fires together with an A/B edge, in either order: hence
// the default tolerance of 1 count.
//
// Faults.
//  - Contact bounce: an edge that toggles back the line of the last
//    accepted step within debounce_ns of it. The pair cancels (the count
//    follows the levels, so it returns to its value before the pair) and
//    both edges are kept out of the edge-time ring and the direction.
//    Counted in bounces_filtered.
//  - Missed edge (illegal transition): an event whose level equals the
//    level the decoder already has for that line, i.e. the line toggled
//    twice and one of the edges was lost (both lines changed between two
//    observed states). Counted in illegal_transitions, never absorbed
//    silently. While turning, edges alternate A, B, A, B; a lost edge of
//    line L shows as: L, other line (+d), other line again (read as -d, a
//    reversal), L with an unchanged level. That signature is repaired: the
//    motor kept turning, the 4 counts of the lost cycle are added
//    (corrected_cycles) and the false reversal leaves the edge ring. Any
//    other missed edge (the motor reversing as well) leaves the count as
//    the levels give it and restarts the edge ring. A repeated level within
//    debounce_ns of the previous event on the same line is bounce (a late
//    level read), not a missed edge.
//  - Stall: while rotation is expected, no net motion (the position moving
//    kStallDitherCounts from where it last did) for longer than
//    stall_timeout_ns sets stalled and counts a stall; motion clears it.
//    A stopped motor may dither by a count; that is not motion.
//
// Interpolation. The last kRingSize accepted edges (time, edge position)
// are kept. angle_at(t) interpolates linearly between the two edges around
// t; after the last edge it extrapolates with the estimated velocity, but
// never past the next edge (at most one count); before the oldest kept edge
// it extrapolates back from it. The angular velocity is the mean over the
// last kVelocityEdges edges of the current direction (unknown until there
// are two). angle_at() is NaN before the first index (and for times before
// it), uses the latest zero, and returns [0, 2pi).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>

#include "platform/clock/clock.hpp"

namespace rivermap::drivers::gpio_encoder {

struct DecoderConfig {
  std::int32_t counts_per_rev = 4096;           // [ticks] x4 counts per revolution
  std::int64_t debounce_ns = 5'000;             // [ns] reversal within this = bounce
  std::int64_t stall_timeout_ns = 200'000'000;  // [ns] no motion for this while expected rotating = stall
  std::int32_t index_tolerance_counts = 1;      // [ticks] index errors above this are counted
  bool invert_direction = false;                // B leads A when turning forward
  bool expect_rotation = true;                  // stall detection armed
};

enum class Channel : std::uint8_t { kA = 0, kB = 1 };

enum class EdgeOutcome : std::uint8_t {
  kStep,        // one count, accepted
  kBounce,      // filtered (the pair cancelled, or a repeated level within debounce)
  kMissedEdge,  // illegal transition, counted (and corrected when it can be)
};

enum class IndexOutcome : std::uint8_t {
  kIgnored,  // the other edge of the pulse, or a repeated level
  kZeroed,   // the index edge: count re-zeroed
};

struct DecoderCounters {
  std::uint64_t steps = 0;                // accepted quadrature steps (bounce pairs excluded)
  std::uint64_t illegal_transitions = 0;  // missed edges
  std::uint64_t corrected_cycles = 0;     // missed edges repaired by +-4 counts
  std::uint64_t bounces_filtered = 0;
  std::uint64_t index_pulses = 0;         // index edges that zeroed the count
  std::uint64_t index_errors = 0;         // of those, with |error| > tolerance
  std::int32_t last_index_error = 0;      // [ticks] at the last index (0 at the first)
  std::uint64_t stalls = 0;               // transitions into stalled
};

class QuadratureDecoder {
 public:
  static constexpr std::size_t kRingSize = 256;      // edge history for angle_at (62 ms at 4096 edges/s)
  static constexpr std::size_t kVelocityEdges = 16;  // edges in the velocity estimate
  static constexpr std::int64_t kStallDitherCounts = 2;

  explicit QuadratureDecoder(const DecoderConfig& config);

  // Starts over: the lines' current levels at mission time t_ns (stall
  // timing starts here). Counters are kept.
  void reset(bool a, bool b, bool index, TimeNs t_ns);

  // An edge on A or B: the line's new level at mission time t_ns. Times
  // earlier than the last edge (a reordered batch) are taken as that time.
  EdgeOutcome on_edge(Channel ch, bool level, TimeNs t_ns);
  // An edge on the index line.
  IndexOutcome on_index(bool level, TimeNs t_ns);

  // Stall detection at mission time now_ns. Returns true on the transition
  // into stalled.
  bool update_stall(TimeNs now_ns);
  // Arms/disarms stall detection (the motor commanded on/off); arming
  // restarts the timeout at now_ns and disarming clears stalled.
  void set_expect_rotation(bool expect, TimeNs now_ns);

  std::int64_t position() const { return position_; }
  std::int32_t count() const { return static_cast<std::int32_t>(position_ - index_position_); }
  std::uint32_t revolutions() const { return revolutions_; }
  std::int32_t counts_per_rev() const { return config_.counts_per_rev; }
  bool indexed() const { return indexed_; }
  bool stalled() const { return stalled_; }
  int direction() const { return direction_; }  // +1, -1, 0 = no step yet
  // Angle of the current count in [0, 2pi); NaN before the first index.
  double angle_rad() const;
  // Continuous sweep angle at mission time t_ns (see above).
  double angle_at(TimeNs t_ns) const;
  // [rad/s] signed, from the edge ring; 0 while stalled; NaN when unknown.
  double angular_velocity_rad_s() const;
  TimeNs last_edge_ns() const { return last_edge_ns_; }
  const DecoderCounters& counters() const { return counters_; }

 private:
  struct EdgeRecord {
    TimeNs t_ns;
    std::int64_t boundary;  // edge position in counts (total)
    std::int8_t step;       // +1 / -1
    Channel ch;
  };

  int step_for(Channel ch, bool level) const;
  void ring_push(const EdgeRecord& r);
  void ring_pop_back();
  const EdgeRecord& ring_at(std::size_t i) const { return ring_[(ring_head_ + i) % kRingSize]; }
  const EdgeRecord& ring_back() const { return ring_at(ring_size_ - 1); }
  void note_motion(TimeNs t_ns);
  // [counts/ns]; false when fewer than two edges.
  bool velocity_counts_per_ns(double& v) const;
  double position_at(TimeNs t_ns) const;

  DecoderConfig config_;
  bool a_ = false, b_ = false, index_level_ = false;
  std::int64_t position_ = 0;
  std::int64_t index_position_ = 0;
  bool indexed_ = false;
  TimeNs first_index_ns_ = 0;
  std::uint32_t revolutions_ = 0;
  int direction_ = 0;
  TimeNs last_edge_ns_ = 0;

  // Per line: the last event's time, the position after it, its step (0 = none/filtered).
  std::array<TimeNs, 2> line_t_ns_{};
  std::array<std::int64_t, 2> line_position_{};
  std::array<int, 2> line_step_{};
  std::array<bool, 2> line_seen_{};
  // The line's history before its last accepted step (restored when a bounce cancels that step).
  std::array<std::int64_t, 2> saved_line_position_{};
  std::array<int, 2> saved_line_step_{};
  // Accepted steps of the other line since this line's last event.
  std::array<int, 2> other_steps_since_{};
  std::array<int, 2> saved_other_steps_{};

  std::array<EdgeRecord, kRingSize> ring_{};
  std::size_t ring_head_ = 0;
  std::size_t ring_size_ = 0;

  bool expect_rotation_ = true;
  bool stalled_ = false;
  std::int64_t motion_anchor_ = 0;
  TimeNs motion_anchor_ns_ = 0;

  DecoderCounters counters_;
};

}  // namespace rivermap::drivers::gpio_encoder

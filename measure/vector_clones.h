// STATION_VECTOR_CLONES: marks a hot image loop to be compiled twice, for AVX2 and for the
// baseline x86-64, the choice made at run time by the CPU (GCC's target_clones). Elsewhere empty.
// The loops so marked are written for the vectoriser; measure/CMakeLists.txt raises GCC's cost
// model for their files.
#pragma once

#include <cstring>

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define STATION_VECTOR_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define STATION_VECTOR_CLONES
#endif

namespace station::measure {

// Eight floats in one register (GCC's and Clang's vector extension): one 256-bit AVX register in
// the x86-64-v3 clone, two SSE registers in the baseline one. Sums kept in such values stay in
// registers over a loop (plain float arrays are kept on the stack, a load and a store per step).
using Vec8 = float __attribute__((vector_size(32)));
constexpr int kLanes = 8;

// Inlined into each clone: a call would pass the registers through memory. GCC's -Wpsabi note
// (a 32-byte vector is passed differently with and without AVX) therefore does not apply; it is
// off for the library (measure/CMakeLists.txt).
#define STATION_INLINE inline __attribute__((always_inline))
STATION_INLINE Vec8 load8(const float* p) {
  Vec8 v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
STATION_INLINE void store8(float* p, const Vec8& v) { std::memcpy(p, &v, sizeof v); }
// The first `count` (< kLanes) lanes: the end of a row.
STATION_INLINE void store_part(float* p, const Vec8& v, int count) {
  for (int i = 0; i < count; ++i) p[i] = v[i];
}
STATION_INLINE Vec8 splat(float w) { return Vec8{} + w; }
// The sum of the lanes, as a tree: the halves, then pairs.
STATION_INLINE float horizontal_sum(const Vec8& v) {
  using Vec4 = float __attribute__((vector_size(16)));
  Vec4 lo, hi;
  std::memcpy(&lo, &v, sizeof lo);
  std::memcpy(&hi, reinterpret_cast<const char*>(&v) + sizeof lo, sizeof hi);
  const Vec4 s = lo + hi;
  return (s[0] + s[2]) + (s[1] + s[3]);
}

}  // namespace station::measure

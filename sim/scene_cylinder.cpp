// Ray casting of the cylindrical part and its laser stripe.
#include "sim/scene_cylinder.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <numbers>
#include <type_traits>
#include <vector>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include <Eigen/Geometry>

// STATION_SIM_AVX2: the renderer's rays are cast by AVX2 kernels (four lanes a register) where
// the CPU has AVX2, chosen at run time. Only AVX2, not x86-64-v3: its FMA would let the compiler
// fuse a * b + c, which rounds once where the scalar rounds twice.
#if defined(__x86_64__) && defined(__GNUC__)
#define STATION_SIM_AVX2 1
#define SIM_AVX2 __attribute__((target("avx2")))
#else
#define STATION_SIM_AVX2 0
#endif

namespace station::sim {

namespace {

// exp(x) is 0 in double below about -745.13 (half the smallest subnormal); a margin on that.
constexpr double kExpUnderflow = -746.0;
constexpr double kInfinity = std::numeric_limits<double>::infinity();

// The renderer's rays are cast several at a time, in the lanes of vector registers: T = Lanes4
// in the AVX2 kernels; without AVX2, one ray at a time (T = double) and the lit hits' work in
// Lanes2 (SSE2). A ray's intersection, irradiance, offset from the sheet and stripe are chains
// of divisions and roots, which one vector instruction does for all lanes at the cost of one.
// trace() casts one ray. Every lane takes the IEEE operations of the scalar in the same order
// (sums left to right, as Eigen's fixed-size dot products and norms; exp and hypot lane by lane),
// so that all give the same bits.
//
// Doubles in GCC's and Clang's vector extension, as measure/vector_clones.h's floats; a mask has
// all bits set where true.
using Lanes2 = double __attribute__((vector_size(2 * sizeof(double))));
using Lanes4 = double __attribute__((vector_size(4 * sizeof(double))));
// The widest lanes: lists of hits are padded to a whole number of them.
constexpr int kMaxLanes = 4;

template <typename T>
constexpr int lanes_of = static_cast<int>(sizeof(T) / sizeof(double));

template <typename T>
using Mask = std::conditional_t<std::is_same_v<T, double>, bool, decltype(T{} < T{})>;

// Inlined, functions and lambdas: a call would pass the lanes through memory, and from the AVX2
// kernels to a function compiled for the baseline it would pass them otherwise than the callee
// takes them (GCC's -Wpsabi note; sim/CMakeLists.txt turns it off for this file).
#define SIM_LANES_INLINE inline __attribute__((always_inline))
#define SIM_LANES_LAMBDA __attribute__((always_inline))

template <typename T>
SIM_LANES_INLINE T splat(double v) {
  if constexpr (std::is_same_v<T, double>) {
    return v;
  } else {
    T out;  // not T{} + v, which turns -0 into +0
    for (int i = 0; i < lanes_of<T>; ++i) out[i] = v;
    return out;
  }
}

// Lanes of f(0), f(1), ...: built in registers (stores of the parts and a load of the whole would
// wait on each other).
template <typename T, typename F>
SIM_LANES_INLINE T gather(const F& f) {
  if constexpr (std::is_same_v<T, double>) {
    return f(0);
  } else if constexpr (lanes_of<T> == 2) {
    return T{f(0), f(1)};
  } else {
    static_assert(lanes_of<T> == 4);
    return T{f(0), f(1), f(2), f(3)};
  }
}

template <typename T>
SIM_LANES_INLINE T load(const double* p) {
  T v;
  std::memcpy(&v, p, sizeof v);
  return v;
}

template <typename T>
SIM_LANES_INLINE T where(Mask<T> c, T a, T b) {
  if constexpr (std::is_same_v<T, double>) {
    return c ? a : b;
  } else {
    using Bits = Mask<T>;
    return reinterpret_cast<T>((c & reinterpret_cast<Bits>(a)) | (~c & reinterpret_cast<Bits>(b)));
  }
}
// Lane-wise and, or and not of masks, and of bools for one ray (where & and | would read as
// slips for && and ||).
SIM_LANES_INLINE bool both(bool a, bool b) { return a && b; }
template <typename M>
SIM_LANES_INLINE M both(M a, M b) {
  return a & b;
}
template <typename M, typename... More>
SIM_LANES_INLINE M both(M a, M b, More... more) {
  return both(both(a, b), more...);
}
SIM_LANES_INLINE bool either(bool a, bool b) { return a || b; }
template <typename M>
SIM_LANES_INLINE M either(M a, M b) {
  return a | b;
}
SIM_LANES_INLINE bool not_(bool c) { return !c; }
template <typename M>
SIM_LANES_INLINE M not_(M c) {
  return ~c;
}
SIM_LANES_INLINE bool any_of(bool c) { return c; }
template <typename M>
SIM_LANES_INLINE bool any_of(M c) {
  auto bits = c[0];  // no branch per lane
  for (int i = 1; i < static_cast<int>(sizeof(M) / sizeof(c[0])); ++i) bits |= c[i];
  return bits != 0;
}
template <typename M>
SIM_LANES_INLINE bool all_of(M c) {
  auto bits = c[0];
  for (int i = 1; i < static_cast<int>(sizeof(M) / sizeof(c[0])); ++i) bits &= c[i];
  return bits != 0;
}
#if defined(__SSE2__)
// The sign bits at once (an SSE2 instruction, which AVX2 code may inline too).
SIM_LANES_INLINE int sign_bits(Mask<Lanes2> c) {
  return _mm_movemask_pd(reinterpret_cast<__m128d>(c));
}
SIM_LANES_INLINE bool any_of(Mask<Lanes2> c) { return sign_bits(c) != 0; }
SIM_LANES_INLINE bool all_of(Mask<Lanes2> c) { return sign_bits(c) == 3; }
SIM_LANES_INLINE bool any_of(Mask<Lanes4> c) {
  return sign_bits(__builtin_shufflevector(c, c, 0, 1) | __builtin_shufflevector(c, c, 2, 3)) != 0;
}
SIM_LANES_INLINE bool all_of(Mask<Lanes4> c) {
  return sign_bits(__builtin_shufflevector(c, c, 0, 1) & __builtin_shufflevector(c, c, 2, 3)) == 3;
}
#endif
// Lane by lane, which the compiler makes one root instruction (scene_cylinder.cpp is compiled
// without errno for the maths functions, sim/CMakeLists.txt, so a root is just the instruction).
SIM_LANES_INLINE double sqrt_of(double x) { return std::sqrt(x); }
template <typename T>
SIM_LANES_INLINE T sqrt_of(T x) {
  return gather<T>([&](int j) SIM_LANES_LAMBDA { return std::sqrt(x[j]); });
}
SIM_LANES_INLINE double abs_of(double x) { return std::abs(x); }
template <typename T>
SIM_LANES_INLINE T abs_of(T x) {
  using Bits = Mask<T>;
  return reinterpret_cast<T>(reinterpret_cast<Bits>(x) & ~reinterpret_cast<Bits>(splat<T>(-0.0)));
}
// Lane by lane: a vector exp would round otherwise than std::exp.
SIM_LANES_INLINE double exp_of(double x) { return std::exp(x); }
template <typename T>
SIM_LANES_INLINE T exp_of(T x) {
  for (int i = 0; i < lanes_of<T>; ++i) x[i] = std::exp(x[i]);
  return x;
}

template <typename T>
struct Vec3 {
  T x, y, z;
};

template <typename T>
SIM_LANES_INLINE Vec3<T> splat3(const Eigen::Vector3d& v) {
  return {splat<T>(v.x()), splat<T>(v.y()), splat<T>(v.z())};
}
template <typename T>
SIM_LANES_INLINE Vec3<T> operator+(const Vec3<T>& a, const Vec3<T>& b) {
  return {a.x + b.x, a.y + b.y, a.z + b.z};
}
template <typename T>
SIM_LANES_INLINE Vec3<T> operator-(const Vec3<T>& a, const Vec3<T>& b) {
  return {a.x - b.x, a.y - b.y, a.z - b.z};
}
template <typename T>
SIM_LANES_INLINE Vec3<T> operator*(const T& s, const Vec3<T>& a) {
  return {s * a.x, s * a.y, s * a.z};
}
template <typename T>
SIM_LANES_INLINE Vec3<T> operator*(const Vec3<T>& a, const T& s) {
  return {a.x * s, a.y * s, a.z * s};
}
template <typename T>
SIM_LANES_INLINE Vec3<T> operator/(const Vec3<T>& a, const T& s) {
  return {a.x / s, a.y / s, a.z / s};
}
template <typename T>
SIM_LANES_INLINE T dot(const Vec3<T>& a, const Vec3<T>& b) {
  return a.x * b.x + a.y * b.y + a.z * b.z;
}
template <typename T>
SIM_LANES_INLINE T squared_norm(const Vec3<T>& a) {
  return dot(a, a);
}
template <typename T>
SIM_LANES_INLINE Vec3<T> where3(const Mask<T>& c, const Vec3<T>& a, const Vec3<T>& b) {
  return {where<T>(c, a.x, b.x), where<T>(c, a.y, b.y), where<T>(c, a.z, b.z)};
}
SIM_LANES_INLINE Vec3<double> where3(bool c, const Vec3<double>& a, const Vec3<double>& b) {
  return c ? a : b;
}

SIM_LANES_INLINE Vec3<double> vec3(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

// Lane j of one value or of lanes.
SIM_LANES_INLINE double lane(double v, int /*j*/) { return v; }
SIM_LANES_INLINE bool lane(bool v, int /*j*/) { return v; }
template <typename T>
SIM_LANES_INLINE auto lane(const T& v, int j) {
  return v[j];
}
template <typename T>
SIM_LANES_INLINE Eigen::Vector3d eigen_of(const Vec3<T>& v, int j = 0) {
  return {lane(v.x, j), lane(v.y, j), lane(v.z, j)};
}

// The part as the ray casting uses it.
struct Shape {
  Eigen::Vector3d axis_point;
  Eigen::Vector3d axis;  // unit
  double radius = 0.0;
  double half_length = 0.0;
};

Shape shape_of(const CylinderPart& part) {
  return {part.axis_point, part.axis_direction, 0.5 * part.diameter_mm, 0.5 * part.length_mm};
}

// The terms of the ray-part intersection that depend on the rays' origin alone.
struct OriginTerms {
  Eigen::Vector3d op = Eigen::Vector3d::Zero();  // origin - axis point, across the axis
  double oaa = 0.0;                              // origin - axis point, along the axis
  double c = 0.0;                                // |op|^2 - radius^2
  double cap_num[2] = {0.0, 0.0};                // side * half_length - oaa, sides -1 and +1
  double scale = 0.0;                            // |op|^2 + radius^2: the side test's rounding
};

OriginTerms origin_terms(const Shape& s, const Eigen::Vector3d& origin) {
  OriginTerms o;
  const Eigen::Vector3d oa = origin - s.axis_point;
  o.oaa = oa.dot(s.axis);
  o.op = oa - o.oaa * s.axis;
  o.c = o.op.squaredNorm() - s.radius * s.radius;
  o.cap_num[0] = -1.0 * s.half_length - o.oaa;
  o.cap_num[1] = 1.0 * s.half_length - o.oaa;
  o.scale = o.op.squaredNorm() + s.radius * s.radius;
  return o;
}

// Where rays from the origin of `o` first meet the part.
template <typename T>
struct Hits {
  T t = splat<T>(kInfinity);
  Mask<T> side{};  // the side, unless a cap is nearer
  Mask<T> cap{};
  Vec3<T> normal{};  // unit, outwards; undefined where neither
};

// For one ray (T = double) or lanes of rays. One ray leaves each part of the test early where it
// can (most rays miss the part); lanes skip a part only where none of them needs it.
template <typename T>
SIM_LANES_INLINE Hits<T> intersect(const Shape& s, const OriginTerms& o, const Vec3<T>& direction) {
  Hits<T> h;
  const Vec3<T> axis = splat3<T>(s.axis);
  const Vec3<T> op = splat3<T>(o.op);
  const T da = dot(direction, axis);
  const Vec3<T> dp = direction - da * axis;  // components across the axis
  // Side: |op + t dp| = r, the nearer root (the far one is the inside of the back wall).
  const T a2 = squared_norm(dp);
  const T b = dot(op, dp);
  const T disc = b * b - a2 * o.c;
  const Mask<T> real = both(a2 > 0.0, disc >= 0.0);
  if (any_of(real)) {
    const T t = (-b - sqrt_of(where<T>(real, disc, splat<T>(0.0)))) / a2;
    h.side = both(real, t > 0.0, abs_of(splat<T>(o.oaa) + t * da) <= s.half_length);
    h.t = where<T>(h.side, t, h.t);
    if (any_of(h.side)) h.normal = (op + t * dp) / splat<T>(s.radius);
  }
  // End caps, at side * half_length along the axis. A cap's test below fails, and needs no
  // division, for a cap behind the origin (numerator and da of opposite signs), for one clearly
  // beyond the side's hit (num / da > t by far more than a rounding), and where the ray misses
  // the infinite cylinder by far more than a rounding: then |op + t dp|^2 > r^2 at every t, the
  // caps' t too. (disc is rounded by some 16 ulp of a2 (|op|^2 + r^2), the caps' |op + t dp|^2
  // by some 100 of that scale: 1e-9 leaves a margin of 10^5. The quotient must be finite too,
  // else inf * 0 makes the caps' test NaN, which it passes.)
  const double num_max = std::max(std::abs(o.cap_num[0]), std::abs(o.cap_num[1]));
  const Mask<T> misses = both(disc<-1e-9 * o.scale * a2, abs_of(da) * 1e300> num_max);
  for (int k = 0; k < 2; ++k) {
    const double num = o.cap_num[k];
    const Mask<T> ahead = both(da != 0.0, num > 0.0 ? Mask<T>(da > 0.0) : not_(da > 0.0));
    const Mask<T> beyond = both(h.t<kInfinity, std::abs(num)> abs_of(h.t * da) * (1.0 + 1e-9));
    const Mask<T> open = both(ahead, not_(either(beyond, misses)));
    if (!any_of(open)) continue;
    const T t = splat<T>(num) / da;
    const Mask<T> hit =
        both(open, t > 0.0, not_(t >= h.t), not_(squared_norm(op + t * dp) > s.radius * s.radius));
    h.t = where<T>(hit, t, h.t);
    h.side = both(h.side, not_(hit));
    h.cap = either(h.cap, hit);
    h.normal = where3(hit, splat3<T>((k == 0 ? -1.0 : 1.0) * s.axis), h.normal);
  }
  return h;
}

std::uint32_t region_of(bool side, bool cap) {
  return cap ? kCylinderCap : side ? kCylinderSurface : kCylinderBackground;
}

float ambient_of(const CylinderLook& look, std::uint32_t region) {
  if (region == kCylinderBackground) return static_cast<float>(look.background_e_per_us);
  return static_cast<float>(region == kCylinderSurface ? look.surface_e_per_us : look.cap_e_per_us);
}

// The sheet's irradiance of surface points P with unit normals `normal` (LaserSheet's
// definition), 0 where the sheet does not reach them.
template <typename T>
SIM_LANES_INLINE T irradiance_at(const LaserSheet& L, const Vec3<T>& P, const Vec3<T>& normal) {
  const Vec3<T> to_source = splat3<T>(L.source) - P;
  const T dist = sqrt_of(squared_norm(to_source));
  const T cos_incidence = dot(normal, to_source) / dist;
  const T irradiance = L.peak_e_per_us * cos_incidence * L.reference_distance_mm / dist;
  return where<T>(cos_incidence > 0.0, irradiance, splat<T>(0.0));
}

// The scalar form, without its work where the surface faces away from the source (there the
// cosine above is <= 0 or NaN: 0 too).
double irradiance_at(const LaserSheet& L, const Eigen::Vector3d& P, const Eigen::Vector3d& normal) {
  const Eigen::Vector3d to_source = L.source - P;
  if (!(normal.dot(to_source) > 0.0)) return 0.0;
  return irradiance_at<double>(L, vec3(P), vec3(normal));
}

// Where hit points X with unit normals n lie against the sheet: d, mm from the central plane,
// and its image gradient, mm per px along u and v (0 where a ray has no footprint).
template <typename T>
struct SheetOffset {
  T d;
  T d_du;
  T d_dv;
};

template <typename T>
SIM_LANES_INLINE SheetOffset<T> sheet_offset(const LaserSheet& L, const Vec3<T>& direction,
                                             const Vec3<T>& ddir_du, const Vec3<T>& ddir_dv,
                                             const T& t, const Vec3<T>& X, const Vec3<T>& n) {
  const Vec3<T> N = splat3<T>(L.normal);
  SheetOffset<T> s;
  s.d = dot(X - splat3<T>(L.source), N);
  // Image gradient of d: a ray differential moves the hit point within the tangent plane by
  // t (dr - r (n . dr) / (n . r)) (Igehy 1999, sec. 3.1).
  const T rn = dot(direction, n);
  const Mask<T> footprint = rn != 0.0;
  const auto moved = [&](const Vec3<T>& dr) SIM_LANES_LAMBDA {
    const T along_r = dot(n, dr) / rn;
    return where<T>(footprint, dot(N, t * (dr - direction * along_r)), splat<T>(0.0));
  };
  s.d_du = moved(ddir_du);
  s.d_dv = moved(ddir_dv);
  return s;
}

// stripe_at's offset is x / (2 sigma) = d / sqrt(w^2 + 4 |grad d|^2 psf^2), w the 1/e^2
// half-width: its square, d^2 / (w^2 + 4 (d_du^2 + d_dv^2) psf^2), needs neither hypot nor a
// root, and differs from stripe_at's by rounding only (a few 1e-16). Beyond widths^2 by more
// than kSheetMargin, whatever the rounding, stripe_at's offset is beyond `widths` too. False
// where stripe_at takes the sharp sheet's path (no footprint) or where its figures could
// overflow or underflow (far outside any real scene). `denominator` gets the square's.
template <typename T>
SIM_LANES_INLINE Mask<T> sheet_beyond(const LaserSheet& L, const SheetOffset<T>& s,
                                      double psf_sigma_px, double widths, T* denominator) {
  constexpr double kSheetMargin = 1e-6;  // relative; stripe_at rounds its offset to float
  const double half_width = 0.5 * L.width_mm;
  const double w2 = half_width * half_width;
  const T g2 = s.d_du * s.d_du + s.d_dv * s.d_dv;
  const T d2 = s.d * s.d;
  *denominator = w2 + 4.0 * g2 * (psf_sigma_px * psf_sigma_px);
  const Mask<T> beyond =
      both(g2 > 1e-100, g2 < 1e100,
           d2<1e60 * w2, d2> widths * widths * (1.0 + kSheetMargin) * *denominator);
  return (w2 > 1e-100 && w2 < 1e100) ? beyond : Mask<T>{};
}

// The blurred stripe of CylinderScene::laser_at where the ray has a footprint (grad, the image
// gradient of d, > 0 and finite), the offset in `offset` unless that is null. amplitude() gives
// the irradiance at X, asked for only where the stripe's weight is not taken elsewhere.
template <typename T, typename Amplitude>
SIM_LANES_INLINE T blurred_stripe_at(const CylinderSceneParams& p, const Vec3<T>& n,
                                     const Vec3<T>& X, const T& d, const T& grad,
                                     const Amplitude& amplitude, double psf_sigma_px, T* offset) {
  const double half_width = 0.5 * p.laser.width_mm;
  const T sigma_line = splat<T>(0.5 * half_width) / grad;  // px; the 1/e^2 half-width is 2 sigma
  const T sigma = sqrt_of(sigma_line * sigma_line + splat<T>(psf_sigma_px * psf_sigma_px));
  const T x = d / grad;  // px from the stripe's centre, across it
  if (offset != nullptr) *offset = x / (2.0 * sigma);
  // Far from the sheet the Gaussian below is exactly 0 in double (exp underflows below -745.2),
  // whatever the weight (which the scalar then skips).
  const T exponent = -0.5 * x * x / (sigma * sigma);
  const Mask<T> dark = exponent < kExpUnderflow;
  if constexpr (std::is_same_v<T, double>) {
    if (dark) return 0.0;
  }
  // Before the weight, where a call spills fewer lanes; 1 in dark lanes, where exp is slow.
  const T gaussian = exp_of(where<T>(dark, splat<T>(0.0), exponent));
  // The light lies within the sheet; the blur spreads it over sigma. A blurred sample at x from
  // the centre gathers the sheet's light from around x sigma_line^2 / sigma^2 (the product of
  // the two Gaussians), so the irradiance is taken there, not at the sample: taken at the sample,
  // its slope across the stripe (the surface turning under a sheet that crosses the part's
  // generators obliquely) would be spread by the blur too, and move the stripe's centre.
  const Vec3<T> N = splat3<T>(p.laser.normal);
  const Vec3<T> along = N - n * dot(n, N);  // d's gradient on the surface
  const T along2 = squared_norm(along);
  T weight;
  if (!(psf_sigma_px > 0.0)) {
    weight = amplitude();
  } else {
    const T keep = sigma_line * sigma_line / (sigma * sigma);
    const T shift = (1.0 - keep) * d;  // mm along d's gradient
    const Vec3<T> P = X - shift * along / along2;
    const Vec3<T> axis = splat3<T>(p.part.axis_direction);
    Vec3<T> r = P - splat3<T>(p.part.axis_point);
    r = r - dot(r, axis) * axis;
    const T r2 = squared_norm(r);
    // The side: radial; an end cap keeps its normal.
    const Mask<T> radial = both(abs_of(dot(n, axis)) < 0.5, r2 > 0.0);
    const Vec3<T> normal = where3(radial, r / sqrt_of(r2), n);
    weight = irradiance_at(p.laser, P, normal);
    const Mask<T> moved = along2 > 1e-12;  // else the irradiance at X
    if constexpr (std::is_same_v<T, double>) {
      if (!moved) weight = amplitude();
    } else {
      if (any_of(not_(moved))) weight = where<T>(moved, weight, amplitude());
    }
  }
  return where<T>(dark, splat<T>(0.0), weight * sigma_line / sigma * gaussian);
}

// CylinderScene::laser_at from the hit point X with unit normal n, its offset from the sheet
// and the irradiance there (> 0).
float stripe_at(const CylinderSceneParams& p, const Eigen::Vector3d& n, const Eigen::Vector3d& X,
                const SheetOffset<double>& s, double amplitude, double psf_sigma_px,
                float* offset) {
  const double grad = std::hypot(s.d_du, s.d_dv);
  if (!(grad > 0.0) || !std::isfinite(grad)) {
    // No footprint: the sharp sheet.
    const double off = s.d / (0.5 * p.laser.width_mm);
    *offset = static_cast<float>(off);
    return static_cast<float>(amplitude * std::exp(-2.0 * off * off));
  }
  double off = 0.0;
  const double value = blurred_stripe_at<double>(
      p, vec3(n), vec3(X), s.d, grad, [amplitude]() SIM_LANES_LAMBDA { return amplitude; },
      psf_sigma_px, &off);
  *offset = static_cast<float>(off);
  return static_cast<float>(value);
}

// Many hits' vectors, coordinate by coordinate, so that consecutive ones load into lanes as they
// lie.
struct Column3 {
  std::vector<double> x, y, z;
  void resize(size_t n) {
    x.resize(n);
    y.resize(n);
    z.resize(n);
  }
  void set(int i, const Eigen::Vector3d& v) {
    x[i] = v.x();
    y[i] = v.y();
    z[i] = v.z();
  }
  Eigen::Vector3d at(int i) const { return {x[i], y[i], z[i]}; }
  template <typename T>
  SIM_LANES_INLINE Vec3<T> lanes(int i) const {
    return {load<T>(&x[i]), load<T>(&y[i]), load<T>(&z[i])};
  }
};

// The lit hits of a call (on the part, facing the source), whose offsets from the sheet are
// worked out lanes at a time. `index` is the ray's place in the call.
struct LitHits {
  int count = 0;
  std::vector<int> index;
  std::vector<double> t;
  Column3 X, n, direction, ddir_du, ddir_dv;
  // Differentials shared by all hits (a pixel's samples) instead of ddir_du and ddir_dv.
  bool shared_ddir = false;
  Eigen::Vector3d shared_du, shared_dv;

  // Room for the bundle's hits and the padding.
  void clear(const RayBundle& rays) {
    count = 0;
    shared_ddir = rays.ddirs_du.empty() || rays.ddirs_dv.empty();
    shared_du = rays.ddir_du;
    shared_dv = rays.ddir_dv;
    const size_t size = static_cast<size_t>(rays.count) + kMaxLanes;
    if (index.size() >= size) return;
    index.resize(size);
    t.resize(size);
    for (Column3* c : {&X, &n, &direction, &ddir_du, &ddir_dv}) c->resize(size);
  }
  // Ray k of the bundle, hit at t_hit in X_hit with normal n_hit.
  void push(const RayBundle& rays, int k, double t_hit, const Eigen::Vector3d& X_hit,
            const Eigen::Vector3d& n_hit) {
    index[count] = k;
    t[count] = t_hit;
    X.set(count, X_hit);
    n.set(count, n_hit);
    direction.set(count, rays.directions[k]);
    if (!shared_ddir) {
      ddir_du.set(count, rays.ddirs_du[k]);
      ddir_dv.set(count, rays.ddirs_dv[k]);
    }
    ++count;
  }
  // The last hit repeated up to a whole number of the widest lanes (the copies are dropped).
  void pad() {
    for (int i = count; i > 0 && i % kMaxLanes != 0; ++i) {
      t[i] = t[i - 1];
      for (Column3* c : {&X, &n, &direction, &ddir_du, &ddir_dv}) c->set(i, c->at(i - 1));
    }
  }
  template <typename T>
  SIM_LANES_INLINE SheetOffset<T> sheet_offset_at(const LaserSheet& L, int i) const {
    const Vec3<T> du = shared_ddir ? splat3<T>(shared_du) : ddir_du.lanes<T>(i);
    const Vec3<T> dv = shared_ddir ? splat3<T>(shared_dv) : ddir_dv.lanes<T>(i);
    return sheet_offset(L, direction.lanes<T>(i), du, dv, load<T>(&t[i]), X.lanes<T>(i),
                        n.lanes<T>(i));
  }
};

// The lit hits near enough the sheet for its Gaussian not to underflow: their stripes are worked
// out lanes at a time.
struct NearHits {
  int count = 0;
  std::vector<int> index;
  Column3 X, n;
  std::vector<double> d, d_du, d_dv;

  void clear(int rays) {
    count = 0;
    const size_t size = static_cast<size_t>(rays) + kMaxLanes;
    if (index.size() >= size) return;
    index.resize(size);
    X.resize(size);
    n.resize(size);
    d.resize(size);
    d_du.resize(size);
    d_dv.resize(size);
  }
  void push(int k, const Eigen::Vector3d& X_hit, const Eigen::Vector3d& n_hit, double d_hit,
            double d_du_hit, double d_dv_hit) {
    index[count] = k;
    X.set(count, X_hit);
    n.set(count, n_hit);
    d[count] = d_hit;
    d_du[count] = d_du_hit;
    d_dv[count] = d_dv_hit;
    ++count;
  }
  void pad() {
    for (int i = count; i > 0 && i % kMaxLanes != 0; ++i) {
      X.set(i, X.at(i - 1));
      n.set(i, n.at(i - 1));
      d[i] = d[i - 1];
      d_du[i] = d_du[i - 1];
      d_dv[i] = d_dv[i - 1];
    }
  }
  SheetOffset<double> sheet(int i) const { return {d[i], d_du[i], d_dv[i]}; }
};

// One thread's hit lists, sized once and reused.
struct ShadingScratch {
  LitHits lit;
  NearHits near;
};

ShadingScratch& shading_scratch() {
  thread_local ShadingScratch s;
  return s;
}

float stripe_of(const CylinderSceneParams& p, const Eigen::Vector3d& X, const Eigen::Vector3d& n,
                const SheetOffset<double>& s, double psf_sigma_px) {
  const double amplitude = irradiance_at(p.laser, X, n);
  if (!(amplitude > 0.0)) return 0.0f;
  float offset = 0.0f;
  return stripe_at(p, n, X, s, amplitude, psf_sigma_px, &offset);
}

// The kernels over the lists, for lanes T.

// The near hits among the lit ones of a bundle's samples, into `near`.
template <typename T>
SIM_LANES_INLINE void find_near(const LaserSheet& L, const LitHits& lit, double psf_sigma_px,
                                NearHits* near) {
  const double dark_widths = std::sqrt(-0.5 * kExpUnderflow);  // -2 offset^2 < kExpUnderflow
  for (int i = 0; i < lit.count; i += lanes_of<T>) {
    const SheetOffset<T> s = lit.sheet_offset_at<T>(L, i);
    T denominator;
    const Mask<T> dark = sheet_beyond(L, s, psf_sigma_px, dark_widths, &denominator);
    for (int j = 0; j < std::min(lanes_of<T>, lit.count - i); ++j) {
      if (dark[j]) continue;
      near->push(lit.index[i + j], lit.X.at(i + j), lit.n.at(i + j), s.d[j], s.d_du[j], s.d_dv[j]);
    }
  }
}

// stripe_of of the near hits, into laser[near.index[...]]; one by one for lanes where any hit
// has no footprint.
template <typename T>
SIM_LANES_INLINE void stripes_of(const CylinderSceneParams& p, const NearHits& near,
                                 double psf_sigma_px, float* laser) {
  const LaserSheet& L = p.laser;
  for (int i = 0; i < near.count; i += lanes_of<T>) {
    const int lanes = std::min(lanes_of<T>, near.count - i);
    T grad;
    bool footprint = true;
    for (int j = 0; j < lanes_of<T>; ++j) {
      grad[j] = std::hypot(near.d_du[i + j], near.d_dv[i + j]);
      footprint = footprint && grad[j] > 0.0 && std::isfinite(grad[j]);
    }
    if (!footprint) {
      for (int j = 0; j < lanes; ++j) {
        laser[near.index[i + j]] =
            stripe_of(p, near.X.at(i + j), near.n.at(i + j), near.sheet(i + j), psf_sigma_px);
      }
      continue;
    }
    const Vec3<T> X = near.X.lanes<T>(i);
    const Vec3<T> n = near.n.lanes<T>(i);
    T amplitude{};
    bool have_amplitude = false;
    const auto amplitude_at_X = [&]() SIM_LANES_LAMBDA {
      if (!have_amplitude) amplitude = irradiance_at(L, X, n);
      have_amplitude = true;
      return amplitude;
    };
    const T value = blurred_stripe_at(p, n, X, load<T>(&near.d[i]), grad, amplitude_at_X,
                                      psf_sigma_px, static_cast<T*>(nullptr));
    // Lit (irradiance_at > 0) without working it out where its quotients cannot underflow to 0:
    // the bounds are far outside any scene.
    const Vec3<T> to_source = splat3<T>(L.source) - X;
    const bool lit = L.peak_e_per_us >= 1e-50 && L.reference_distance_mm >= 1e-50 &&
                     all_of(both(dot(n, to_source) >= 1e-100, squared_norm(to_source) <= 1e100));
    const T radiance = lit ? value : where<T>(amplitude_at_X() > 0.0, value, splat<T>(0.0));
    for (int j = 0; j < lanes; ++j) laser[near.index[i + j]] = static_cast<float>(radiance[j]);
  }
}

// The corners' lit hits: irradiance and offset, exact within near_widths, rounded beyond.
template <typename T>
SIM_LANES_INLINE void corner_offsets(const CylinderSceneParams& p, const LitHits& lit,
                                     double psf_sigma_px, double near_widths, RaySample* samples) {
  const LaserSheet& L = p.laser;
  for (int i = 0; i < lit.count; i += lanes_of<T>) {
    const T amplitude = irradiance_at(L, lit.X.lanes<T>(i), lit.n.lanes<T>(i));
    const SheetOffset<T> sheet = lit.sheet_offset_at<T>(L, i);
    T denominator;
    const Mask<T> far = sheet_beyond(L, sheet, psf_sigma_px, near_widths, &denominator);
    for (int j = 0; j < std::min(lanes_of<T>, lit.count - i); ++j) {
      RaySample& s = samples[lit.index[i + j]];
      if (!(amplitude[j] > 0.0)) continue;  // laser_offset stays infinite: no light
      if (far[j]) {
        // Far: the offset from its square (sheet_beyond), the stripe's work skipped.
        const double offset = std::sqrt(sheet.d[j] * sheet.d[j] / denominator[j]);
        s.laser_offset = static_cast<float>(std::copysign(offset, sheet.d[j]));
        continue;
      }
      const SheetOffset<double> one{sheet.d[j], sheet.d_du[j], sheet.d_dv[j]};
      s.laser = stripe_at(p, lit.n.at(i + j), lit.X.at(i + j), one, amplitude[j], psf_sigma_px,
                          &s.laser_offset);
    }
  }
}

// Casts the bundle's rays T at a time, and hands each group to take(k, lanes, hit, X, lit): rays
// k .. k + lanes - 1, their hits and hit points, and where they are lit (on the part and facing
// the source; elsewhere irradiance_at is 0).
template <typename T, typename Take>
SIM_LANES_INLINE void cast(const CylinderSceneParams& p, const RayBundle& rays, const Take& take) {
  const Shape shape = shape_of(p.part);
  const OriginTerms o = origin_terms(shape, rays.origin);
  const Vec3<T> origin = splat3<T>(rays.origin);
  const Vec3<T> source = splat3<T>(p.laser.source);
  const RayVectors& d = rays.directions;
  constexpr int kWidth = lanes_of<T>;
  for (int k = 0; k < rays.count; k += kWidth) {
    const int lanes = std::min(kWidth, rays.count - k);
    Vec3<T> direction;
    if (lanes == kWidth) {
      direction = {load<T>(d.x + k), load<T>(d.y + k), load<T>(d.z + k)};
    } else {
      // The end of the bundle: the last ray repeated (its copies are dropped).
      const auto at = [&](const double* c) SIM_LANES_LAMBDA {
        return gather<T>([&](int j) SIM_LANES_LAMBDA { return c[k + std::min(j, lanes - 1)]; });
      };
      direction = {at(d.x), at(d.y), at(d.z)};
    }
    const Hits<T> hit = intersect<T>(shape, o, direction);
    const Vec3<T> X = origin + hit.t * direction;
    const Mask<T> lit = both(either(hit.side, hit.cap), dot(hit.normal, source - X) > 0.0);
    take(k, lanes, hit, X, lit);
  }
}

// The lit lanes of a group into `lit`.
template <typename T>
SIM_LANES_INLINE void push_lit(const RayBundle& rays, int k, int lanes, const Hits<T>& hit,
                               const Vec3<T>& X, const Mask<T>& lit_mask, LitHits* lit) {
  if (!any_of(lit_mask)) return;
  for (int j = 0; j < lanes; ++j) {
    if (lane(lit_mask, j)) {
      lit->push(rays, k + j, lane(hit.t, j), eigen_of(X, j), eigen_of(hit.normal, j));
    }
  }
}

// CylinderScene::trace_radiance, the rays cast Cast at a time and the lit hits worked out Work at
// a time.
template <typename Cast, typename Work>
SIM_LANES_INLINE void trace_samples(const CylinderSceneParams& p, const RayBundle& rays,
                                    double psf_sigma_px, float* ambient, float* laser) {
  ShadingScratch& scratch = shading_scratch();
  LitHits& lit = scratch.lit;
  NearHits& near = scratch.near;
  lit.clear(rays);
  near.clear(rays.count);
  // The regions' radiances as ambient_of gives them (floats, exact in double).
  const Cast background = splat<Cast>(ambient_of(p.look, kCylinderBackground));
  const Cast surface = splat<Cast>(ambient_of(p.look, kCylinderSurface));
  const Cast cap = splat<Cast>(ambient_of(p.look, kCylinderCap));
  std::fill(laser, laser + rays.count, 0.0f);
  cast<Cast>(p, rays,
             [&](int k, int lanes, const Hits<Cast>& hit, const Vec3<Cast>& X,
                 const Mask<Cast>& lit_mask) SIM_LANES_LAMBDA {
               const Cast radiance =
                   where<Cast>(hit.cap, cap, where<Cast>(hit.side, surface, background));
               for (int j = 0; j < lanes; ++j)
                 ambient[k + j] = static_cast<float>(lane(radiance, j));
               push_lit(rays, k, lanes, hit, X, lit_mask, &lit);
             });
  lit.pad();
  find_near<Work>(p.laser, lit, psf_sigma_px, &near);
  near.pad();
  stripes_of<Work>(p, near, psf_sigma_px, laser);
}

// CylinderScene::trace_corners, the rays cast Cast at a time and the lit hits worked out Work at
// a time.
template <typename Cast, typename Work>
SIM_LANES_INLINE void trace_corners_of(const CylinderSceneParams& p, const RayBundle& rays,
                                       double psf_sigma_px, double near_widths,
                                       RaySample* samples) {
  LitHits& lit = shading_scratch().lit;
  lit.clear(rays);
  cast<Cast>(p, rays,
             [&](int k, int lanes, const Hits<Cast>& hit, const Vec3<Cast>& X,
                 const Mask<Cast>& lit_mask) SIM_LANES_LAMBDA {
               for (int j = 0; j < lanes; ++j) {
                 RaySample& s = samples[k + j];
                 s = RaySample{};
                 s.t = lane(hit.t, j);
                 s.region = region_of(lane(hit.side, j), lane(hit.cap, j));
                 s.ambient = ambient_of(p.look, s.region);
               }
               push_lit(rays, k, lanes, hit, X, lit_mask, &lit);
             });
  lit.pad();
  corner_offsets<Work>(p, lit, psf_sigma_px, near_widths, samples);
}

#if STATION_SIM_AVX2
SIM_AVX2 void trace_samples_avx2(const CylinderSceneParams& p, const RayBundle& rays,
                                 double psf_sigma_px, float* ambient, float* laser) {
  trace_samples<Lanes4, Lanes4>(p, rays, psf_sigma_px, ambient, laser);
}
SIM_AVX2 void trace_corners_avx2(const CylinderSceneParams& p, const RayBundle& rays,
                                 double psf_sigma_px, double near_widths, RaySample* samples) {
  trace_corners_of<Lanes4, Lanes4>(p, rays, psf_sigma_px, near_widths, samples);
}
bool has_avx2() { return __builtin_cpu_supports("avx2"); }
#endif

}  // namespace

CylinderSceneParams default_cylinder_scene(double diameter_mm, double laser_tilt_deg) {
  CylinderSceneParams p;
  p.part.diameter_mm = diameter_mm;
  return tilt_laser(p, laser_tilt_deg);
}

CylinderSceneParams tilt_laser(const CylinderSceneParams& scene, double tilt_deg) {
  CylinderSceneParams out = scene;
  const Eigen::Vector3d n = scene.laser.normal.normalized();
  Eigen::Vector3d ray = scene.part.axis_point - scene.laser.source;
  ray -= ray.dot(n) * n;
  const Eigen::AngleAxisd roll(tilt_deg * std::numbers::pi / 180.0, ray.normalized());
  out.laser.normal = (roll * n).normalized();
  out.laser_tilt_deg = scene.laser_tilt_deg + tilt_deg;
  return out;
}

CylinderScene::CylinderScene(const CylinderSceneParams& params) : params_(params) {
  params_.part.axis_direction.normalize();
  params_.laser.normal.normalize();
}

float CylinderScene::laser_at(const Ray& ray, double t, const Eigen::Vector3d& n,
                              double psf_sigma_px, float* offset) const {
  const LaserSheet& L = params_.laser;
  const Eigen::Vector3d X = ray.origin + t * ray.direction;
  const double amplitude = irradiance_at(L, X, n);
  if (!(amplitude > 0.0)) {
    *offset = std::numeric_limits<float>::infinity();
    return 0.0f;
  }
  const SheetOffset<double> s = sheet_offset<double>(L, vec3(ray.direction), vec3(ray.ddir_du),
                                                     vec3(ray.ddir_dv), t, vec3(X), vec3(n));
  return stripe_at(params_, n, X, s, amplitude, psf_sigma_px, offset);
}

RaySample CylinderScene::trace(const Ray& ray, double psf_sigma_px) const {
  const Shape shape = shape_of(params_.part);
  const Hits<double> hit =
      intersect<double>(shape, origin_terms(shape, ray.origin), vec3(ray.direction));
  RaySample s;
  s.t = hit.t;
  s.region = region_of(hit.side, hit.cap);
  s.ambient = ambient_of(params_.look, s.region);
  if (s.region == kCylinderBackground) return s;
  s.laser = laser_at(ray, s.t, eigen_of(hit.normal), psf_sigma_px, &s.laser_offset);
  return s;
}

// The rays are cast lanes at a time with AVX2, else one by one; the lit hits' irradiance and
// offset from the sheet are worked out lanes at a time.
void CylinderScene::trace_corners(const RayBundle& rays, double psf_sigma_px, double near_widths,
                                  RaySample* samples) const {
#if STATION_SIM_AVX2
  if (has_avx2()) return trace_corners_avx2(params_, rays, psf_sigma_px, near_widths, samples);
#endif
  trace_corners_of<double, Lanes2>(params_, rays, psf_sigma_px, near_widths, samples);
}

// The samples are cast lanes at a time with AVX2, else one by one; the lit hits' offsets from
// the sheet are worked out lanes at a time, and so are the stripes of those near enough the sheet
// for its Gaussian not to underflow.
void CylinderScene::trace_radiance(const RayBundle& rays, double psf_sigma_px, float* ambient,
                                   float* laser) const {
#if STATION_SIM_AVX2
  if (has_avx2()) return trace_samples_avx2(params_, rays, psf_sigma_px, ambient, laser);
#endif
  trace_samples<double, Lanes2>(params_, rays, psf_sigma_px, ambient, laser);
}

}  // namespace station::sim

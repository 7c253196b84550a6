// The fused subtraction and separable Gaussian derivative filter of Steger's detector.
#include "measure/stripe_derivatives.h"

#include <algorithm>
#include <cmath>
#include <type_traits>

#include "measure/vector_clones.h"

namespace station::measure {

namespace {

// The kernels are symmetric (orders 0 and 2) and antisymmetric (order 1) about their centre, as
// Steger's are (set_kernels enforces it): each pair of taps j and taps - 1 - j is summed as the
// sum and the difference of its two inputs, which halves the multiply-adds.

// The row pass: out_o[x] = sum_i k_o[i] in[x + i] for the three orders, for x < n rounded up to a
// whole number of lanes (`in` holds that many + taps - 1 values, the outputs that many). Blocks of
// kRowVectors registers per order keep 3 kRowVectors sums in flight, enough to hide the latency
// of the multiply-adds; the rest of the row goes one register at a time.
constexpr int kRowVectors = 4;
template <int V>
STATION_INLINE void row_block(const float* __restrict in, const float* __restrict k0,
                              const float* __restrict k1, const float* __restrict k2, int radius,
                              int x0, float* __restrict out0, float* __restrict out1,
                              float* __restrict out2) {
  Vec8 a0[V], a1[V], a2[V];
  const Vec8 c0 = splat(k0[radius]), c2 = splat(k2[radius]);
#pragma GCC unroll 4
  for (int v = 0; v < V; ++v) {
    const Vec8 centre = load8(in + x0 + radius + kLanes * v);
    a0[v] = c0 * centre;
    a1[v] = Vec8{};
    a2[v] = c2 * centre;
  }
  for (int j = 0; j < radius; ++j) {
    const Vec8 w0 = splat(k0[j]), w1 = splat(k1[j]), w2 = splat(k2[j]);
#pragma GCC unroll 4
    for (int v = 0; v < V; ++v) {
      const Vec8 lo = load8(in + x0 + j + kLanes * v);
      const Vec8 hi = load8(in + x0 + 2 * radius - j + kLanes * v);
      const Vec8 sum = lo + hi;
      a0[v] += w0 * sum;
      a1[v] += w1 * (lo - hi);
      a2[v] += w2 * sum;
    }
  }
#pragma GCC unroll 4
  for (int v = 0; v < V; ++v) {
    store8(out0 + x0 + kLanes * v, a0[v]);
    store8(out1 + x0 + kLanes * v, a1[v]);
    store8(out2 + x0 + kLanes * v, a2[v]);
  }
}

STATION_VECTOR_CLONES
void row_pass(const float* __restrict in, const float* __restrict k0, const float* __restrict k1,
              const float* __restrict k2, int radius, int n, float* __restrict out0,
              float* __restrict out1, float* __restrict out2) {
  int x0 = 0;
  for (; x0 + kRowVectors * kLanes <= n; x0 += kRowVectors * kLanes) {
    row_block<kRowVectors>(in, k0, k1, k2, radius, x0, out0, out1, out2);
  }
  for (; x0 < n; x0 += kLanes) row_block<1>(in, k0, k1, k2, radius, x0, out0, out1, out2);
}

// The column pass of one output row: rows_o[j] are the row-pass results of order o (along x) for
// the input rows y - r .. y + r, each at least n rounded up to whole lanes long; out[d] the six
// outputs' rows (GaussianDerivatives::Index), of which exactly n values are written. Six sums of
// one register each are in flight.
struct ColumnInputs {
  const float* rows[3][32];
};
STATION_VECTOR_CLONES
void column_pass(const ColumnInputs& in, const float* __restrict k0, const float* __restrict k1,
                 const float* __restrict k2, int radius, int n, float* const* out) {
  const Vec8 c0 = splat(k0[radius]), c2 = splat(k2[radius]);
  for (int x = 0; x < n; x += kLanes) {
    const Vec8 h0 = load8(in.rows[0][radius] + x);
    const Vec8 h1 = load8(in.rows[1][radius] + x);
    const Vec8 h2 = load8(in.rows[2][radius] + x);
    Vec8 a_r = c0 * h0, a_ry = Vec8{}, a_ryy = c2 * h0;
    Vec8 a_rx = c0 * h1, a_rxy = Vec8{}, a_rxx = c0 * h2;
    for (int j = 0; j < radius; ++j) {
      const int k = 2 * radius - j;
      const Vec8 w0 = splat(k0[j]), w1 = splat(k1[j]), w2 = splat(k2[j]);
      const Vec8 h0_lo = load8(in.rows[0][j] + x), h0_hi = load8(in.rows[0][k] + x);
      const Vec8 h1_lo = load8(in.rows[1][j] + x), h1_hi = load8(in.rows[1][k] + x);
      const Vec8 h2_sum = load8(in.rows[2][j] + x) + load8(in.rows[2][k] + x);
      const Vec8 h0_sum = h0_lo + h0_hi;
      const Vec8 h1_sum = h1_lo + h1_hi;
      a_r += w0 * h0_sum;
      a_ry += w1 * (h0_lo - h0_hi);
      a_ryy += w2 * h0_sum;
      a_rx += w0 * h1_sum;
      a_rxy += w1 * (h1_lo - h1_hi);
      a_rxx += w0 * h2_sum;
    }
    if (x + kLanes <= n) {
      store8(out[0] + x, a_r);
      store8(out[1] + x, a_rx);
      store8(out[2] + x, a_ry);
      store8(out[3] + x, a_rxx);
      store8(out[4] + x, a_rxy);
      store8(out[5] + x, a_ryy);
    } else {
      store_part(out[0] + x, a_r, n - x);
      store_part(out[1] + x, a_rx, n - x);
      store_part(out[2] + x, a_ry, n - x);
      store_part(out[3] + x, a_rxx, n - x);
      store_part(out[4] + x, a_rxy, n - x);
      store_part(out[5] + x, a_ryy, n - x);
    }
  }
}

// max(on - off, 0) as float, saturating as cv::subtract does for integers; `off` null: `on`.
template <typename T>
STATION_VECTOR_CLONES void subtract_span_typed(const T* __restrict on, const T* __restrict off,
                                               int n, float* __restrict out) {
  if (off == nullptr) {
    for (int x = 0; x < n; ++x) out[x] = static_cast<float>(on[x]);
    return;
  }
  for (int x = 0; x < n; ++x) {
    if constexpr (std::is_floating_point_v<T>) {
      out[x] = std::max(on[x] - off[x], 0.0f);
    } else {
      out[x] = static_cast<float>(std::max(static_cast<int>(on[x]) - static_cast<int>(off[x]), 0));
    }
  }
}

template <typename T>
float subtract_one(const T* on, const T* off, int x) {
  float v = 0.0f;
  subtract_span_typed(on + x, off ? off + x : nullptr, 1, &v);
  return v;
}

}  // namespace

void subtract_span(const std::uint8_t* on, const std::uint8_t* off, int n, float* out) {
  subtract_span_typed(on, off, n, out);
}
void subtract_span(const std::uint16_t* on, const std::uint16_t* off, int n, float* out) {
  subtract_span_typed(on, off, n, out);
}
void subtract_span(const float* on, const float* off, int n, float* out) {
  subtract_span_typed(on, off, n, out);
}

void GaussianDerivatives::set_kernels(const cv::Mat kernels[3]) {
  radius_ = kernels[0].rows / 2;
  for (int o = 0; o < 3; ++o) {
    CV_Assert(kernels[o].type() == CV_32F && kernels[o].rows == 2 * radius_ + 1);
    kernels_[o].assign(kernels[o].ptr<float>(0), kernels[o].ptr<float>(0) + kernels[o].rows);
    // The passes read taps 0 .. radius: the others are their mirror images, (anti)symmetric.
    const float sign = o == 1 ? -1.0f : 1.0f;
    for (int j = 0; j < radius_; ++j) {
      const float mirrored = kernels_[o][2 * radius_ - j];
      CV_Assert(std::abs(mirrored - sign * kernels_[o][j]) <=
                1e-6f * (std::abs(kernels_[o][j]) + 1e-30f));
      kernels_[o][2 * radius_ - j] = sign * kernels_[o][j];
    }
    if (o == 1) CV_Assert(kernels_[o][radius_] == 0.0f);
  }
  ring_width_ = 0;
}

void GaussianDerivatives::reserve(int max_width) {
  // The passes run over whole registers: rows are padded to a multiple of kLanes.
  const int padded = (max_width + kLanes - 1) / kLanes * kLanes;
  if (padded <= ring_width_) return;
  ring_width_ = padded;
  line_.assign(padded + 2 * radius_, 0.0f);
  ring_.assign(3 * static_cast<size_t>(2 * radius_ + 1) * padded, 0.0f);
}

void GaussianDerivatives::compute(const cv::Mat& on, const cv::Mat& off, const cv::Rect& rect,
                                  std::array<cv::Mat, 6>& out) {
  CV_Assert(off.empty() || (off.size() == on.size() && off.type() == on.type()));
  CV_Assert((rect & cv::Rect(0, 0, on.cols, on.rows)) == rect);
  if (rect.empty()) return;
  reserve(rect.width);
  switch (on.depth()) {
    case CV_8U:
      compute_typed<unsigned char>(on, off, rect, out);
      break;
    case CV_16U:
      compute_typed<unsigned short>(on, off, rect, out);
      break;
    default:
      CV_Assert(on.depth() == CV_32F);
      compute_typed<float>(on, off, rect, out);
      break;
  }
}

template <typename T>
void GaussianDerivatives::compute_typed(const cv::Mat& on, const cv::Mat& off, const cv::Rect& rect,
                                        std::array<cv::Mat, 6>& out) {
  const int r = radius_;
  const int taps = 2 * r + 1;
  const int w = rect.width;
  const int padded = (w + kLanes - 1) / kLanes * kLanes;  // what the passes compute
  const int width = on.cols;
  const int height = on.rows;
  // Input columns rect.x - r .. rect.x + w - 1 + r; those outside the frame replicate its border.
  // The padding beyond them repeats the last value; it reaches only outputs that are not written.
  const int x_first = rect.x - r;
  const int inner_begin = std::max(x_first, 0);
  const int inner_end = std::min(rect.x + w + r, width);
  float* line = line_.data();
  // The ring holds the row-pass results of the last `taps` input rows; `slot` is input row yy's.
  const size_t order_stride = static_cast<size_t>(taps) * ring_width_;
  auto ring_row = [&](int order, int slot) {
    return ring_.data() + order * order_stride + static_cast<size_t>(slot) * ring_width_;
  };
  ColumnInputs inputs;
  CV_Assert(taps <= 32);
  float* outputs[6];
  const float* k0 = kernels_[0].data();
  const float* k1 = kernels_[1].data();
  const float* k2 = kernels_[2].data();
  int slot = 0;
  for (int yy = rect.y - r; yy < rect.y + rect.height + r;
       ++yy, slot = slot + 1 == taps ? 0 : slot + 1) {
    const int sy = std::clamp(yy, 0, height - 1);
    const T* on_row = on.ptr<T>(sy);
    const T* off_row = off.empty() ? nullptr : off.ptr<T>(sy);
    subtract_span_typed(on_row + inner_begin, off_row ? off_row + inner_begin : nullptr,
                        inner_end - inner_begin, line + (inner_begin - x_first));
    if (inner_begin > x_first) {
      std::fill(line, line + (inner_begin - x_first), subtract_one(on_row, off_row, 0));
    }
    const int filled = inner_end - x_first;
    if (filled < padded + 2 * r) {
      const float last =
          filled < w + 2 * r ? subtract_one(on_row, off_row, width - 1) : line[filled - 1];
      std::fill(line + filled, line + padded + 2 * r, last);
    }
    row_pass(line, k0, k1, k2, r, padded, ring_row(0, slot), ring_row(1, slot), ring_row(2, slot));
    // Output row y = yy - r has all its input rows now: y - r .. y + r, the oldest in the slot
    // after yy's.
    const int y = yy - r;
    if (y < rect.y) continue;
    for (int j = 0, s = slot + 1 == taps ? 0 : slot + 1; j < taps;
         ++j, s = s + 1 == taps ? 0 : s + 1) {
      for (int o = 0; o < 3; ++o) inputs.rows[o][j] = ring_row(o, s);
    }
    for (int k = 0; k < 6; ++k) outputs[k] = out[k].ptr<float>(y) + rect.x;
    column_pass(inputs, k0, k1, k2, r, w, outputs);
  }
}

}  // namespace station::measure

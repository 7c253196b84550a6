// The fused subtraction and separable Gaussian derivative filter of Steger's detector.
#include "measure/stripe_derivatives.h"

#include <algorithm>
#include <type_traits>

#include "measure/vector_clones.h"

namespace station::measure {

namespace {

// Blocks of kBlock outputs are summed in registers over all taps, so that each input value is
// loaded once per tap and each output stored once; the fixed block length lets the compiler
// vectorise across it whatever the number of taps. The tail of a row is summed one by one.
constexpr int kBlock = 16;

// The row pass: out_o[x] = sum_i k_o[i] in[x + i] for the three orders, x < n.
STATION_VECTOR_CLONES
void row_pass(const float* __restrict in, const float* __restrict k0, const float* __restrict k1,
              const float* __restrict k2, int taps, int n, float* __restrict out0,
              float* __restrict out1, float* __restrict out2) {
  int x0 = 0;
  for (; x0 + kBlock <= n; x0 += kBlock) {
    float a0[kBlock], a1[kBlock], a2[kBlock];
    for (int i = 0; i < kBlock; ++i) {
      a0[i] = k0[0] * in[x0 + i];
      a1[i] = k1[0] * in[x0 + i];
      a2[i] = k2[0] * in[x0 + i];
    }
    for (int j = 1; j < taps; ++j) {
      const float w0 = k0[j], w1 = k1[j], w2 = k2[j];
      const float* src = in + x0 + j;
      for (int i = 0; i < kBlock; ++i) {
        a0[i] += w0 * src[i];
        a1[i] += w1 * src[i];
        a2[i] += w2 * src[i];
      }
    }
    for (int i = 0; i < kBlock; ++i) {
      out0[x0 + i] = a0[i];
      out1[x0 + i] = a1[i];
      out2[x0 + i] = a2[i];
    }
  }
  for (int x = x0; x < n; ++x) {
    float a0 = k0[0] * in[x], a1 = k1[0] * in[x], a2 = k2[0] * in[x];
    for (int j = 1; j < taps; ++j) {
      a0 += k0[j] * in[x + j];
      a1 += k1[j] * in[x + j];
      a2 += k2[j] * in[x + j];
    }
    out0[x] = a0;
    out1[x] = a1;
    out2[x] = a2;
  }
}

// The column pass of one output row: rows_o[j] are the row-pass results of order o (along x) for
// the input rows y - r .. y + r; out[d] the six outputs' rows (GaussianDerivatives::Index).
struct ColumnInputs {
  const float* rows[3][32];
};
STATION_VECTOR_CLONES
void column_pass(const ColumnInputs& in, const float* __restrict k0, const float* __restrict k1,
                 const float* __restrict k2, int taps, int n, float* const* out) {
  float* __restrict r = out[0];
  float* __restrict rx = out[1];
  float* __restrict ry = out[2];
  float* __restrict rxx = out[3];
  float* __restrict rxy = out[4];
  float* __restrict ryy = out[5];
  int x0 = 0;
  for (; x0 + kBlock <= n; x0 += kBlock) {
    float a_r[kBlock] = {}, a_ry[kBlock] = {}, a_ryy[kBlock] = {};
    float a_rx[kBlock] = {}, a_rxy[kBlock] = {}, a_rxx[kBlock] = {};
    for (int j = 0; j < taps; ++j) {
      const float w0 = k0[j], w1 = k1[j], w2 = k2[j];
      const float* __restrict h0 = in.rows[0][j] + x0;
      const float* __restrict h1 = in.rows[1][j] + x0;
      const float* __restrict h2 = in.rows[2][j] + x0;
      for (int i = 0; i < kBlock; ++i) {
        a_r[i] += w0 * h0[i];
        a_ry[i] += w1 * h0[i];
        a_ryy[i] += w2 * h0[i];
        a_rx[i] += w0 * h1[i];
        a_rxy[i] += w1 * h1[i];
        a_rxx[i] += w0 * h2[i];
      }
    }
    for (int i = 0; i < kBlock; ++i) {
      r[x0 + i] = a_r[i];
      rx[x0 + i] = a_rx[i];
      ry[x0 + i] = a_ry[i];
      rxx[x0 + i] = a_rxx[i];
      rxy[x0 + i] = a_rxy[i];
      ryy[x0 + i] = a_ryy[i];
    }
  }
  for (int x = x0; x < n; ++x) {
    float s_r = 0, s_ry = 0, s_ryy = 0, s_rx = 0, s_rxy = 0, s_rxx = 0;
    for (int j = 0; j < taps; ++j) {
      const float h0 = in.rows[0][j][x], h1 = in.rows[1][j][x], h2 = in.rows[2][j][x];
      s_r += k0[j] * h0;
      s_ry += k1[j] * h0;
      s_ryy += k2[j] * h0;
      s_rx += k0[j] * h1;
      s_rxy += k1[j] * h1;
      s_rxx += k0[j] * h2;
    }
    r[x] = s_r;
    rx[x] = s_rx;
    ry[x] = s_ry;
    rxx[x] = s_rxx;
    rxy[x] = s_rxy;
    ryy[x] = s_ryy;
  }
}

// max(on - off, 0) as float, saturating as cv::subtract does for integers; `off` null: `on`.
template <typename T>
STATION_VECTOR_CLONES void subtract_span(const T* __restrict on, const T* __restrict off, int n,
                                         float* __restrict out) {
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
  subtract_span(on + x, off ? off + x : nullptr, 1, &v);
  return v;
}

}  // namespace

void GaussianDerivatives::set_kernels(const cv::Mat kernels[3]) {
  radius_ = kernels[0].rows / 2;
  for (int o = 0; o < 3; ++o) {
    CV_Assert(kernels[o].type() == CV_32F && kernels[o].rows == 2 * radius_ + 1);
    kernels_[o].assign(kernels[o].ptr<float>(0), kernels[o].ptr<float>(0) + kernels[o].rows);
  }
  ring_width_ = 0;
}

void GaussianDerivatives::reserve(int max_width) {
  if (max_width <= ring_width_) return;
  ring_width_ = max_width;
  line_.assign(max_width + 2 * radius_, 0.0f);
  ring_.assign(3 * static_cast<size_t>(2 * radius_ + 1) * max_width, 0.0f);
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
  const int width = on.cols;
  const int height = on.rows;
  // Input columns rect.x - r .. rect.x + w - 1 + r; those outside the frame replicate its border.
  const int x_first = rect.x - r;
  const int inner_begin = std::max(x_first, 0);
  const int inner_end = std::min(rect.x + w + r, width);
  float* line = line_.data();
  auto ring_row = [&](int order, int input_row) {
    const int slot = (input_row % taps + taps) % taps;
    return ring_.data() + (static_cast<size_t>(order) * taps + slot) * w;
  };
  ColumnInputs inputs;
  CV_Assert(taps <= 32);
  float* outputs[6];
  const float* k0 = kernels_[0].data();
  const float* k1 = kernels_[1].data();
  const float* k2 = kernels_[2].data();
  for (int yy = rect.y - r; yy < rect.y + rect.height + r; ++yy) {
    const int sy = std::clamp(yy, 0, height - 1);
    const T* on_row = on.ptr<T>(sy);
    const T* off_row = off.empty() ? nullptr : off.ptr<T>(sy);
    subtract_span(on_row + inner_begin, off_row ? off_row + inner_begin : nullptr,
                  inner_end - inner_begin, line + (inner_begin - x_first));
    if (inner_begin > x_first) {
      std::fill(line, line + (inner_begin - x_first), subtract_one(on_row, off_row, 0));
    }
    const int filled = inner_end - x_first;
    if (filled < w + 2 * r) {
      std::fill(line + filled, line + w + 2 * r, subtract_one(on_row, off_row, width - 1));
    }
    row_pass(line, k0, k1, k2, taps, w, ring_row(0, yy), ring_row(1, yy), ring_row(2, yy));
    // Output row y = yy - r has all its input rows now.
    const int y = yy - r;
    if (y < rect.y) continue;
    for (int o = 0; o < 3; ++o) {
      for (int j = 0; j < taps; ++j) inputs.rows[o][j] = ring_row(o, y - r + j);
    }
    for (int k = 0; k < 6; ++k) outputs[k] = out[k].ptr<float>(y) + rect.x;
    column_pass(inputs, k0, k1, k2, taps, w, outputs);
  }
}

}  // namespace station::measure

// The flat polyline container: points in one array, the start of each polyline in another.
#include "measure/stripe_polylines.h"

#include <cmath>

namespace station::measure {

void Polylines::clear() {
  points_.clear();
  starts_.clear();
}

void Polylines::reserve(int points, int polylines) {
  points_.reserve(points);
  starts_.reserve(polylines);
}

void Polylines::begin_polyline() { starts_.push_back(static_cast<int>(points_.size())); }

void Polylines::push_back(const StripePoint& p) {
  if (starts_.empty()) begin_polyline();
  points_.push_back(p);
}

void Polylines::end_polyline(int min_points) {
  if (starts_.empty()) return;
  if (static_cast<int>(points_.size()) - starts_.back() < min_points) {
    points_.resize(starts_.back());
    starts_.pop_back();
  }
}

std::span<const StripePoint> Polylines::operator[](int i) const {
  const int end = i + 1 < size() ? starts_[i + 1] : total_points();
  return std::span<const StripePoint>(points_.data() + starts_[i], end - starts_[i]);
}

std::span<StripePoint> Polylines::operator[](int i) {
  const int end = i + 1 < size() ? starts_[i + 1] : total_points();
  return std::span<StripePoint>(points_.data() + starts_[i], end - starts_[i]);
}

double Polylines::length_px(int i) const {
  const auto line = (*this)[i];
  double length = 0.0;
  for (size_t k = 1; k < line.size(); ++k) {
    length += std::hypot(line[k].x - line[k - 1].x, line[k].y - line[k - 1].y);
  }
  return length;
}

void Polylines::assign(const Polylines& other) {
  points_.assign(other.points_.begin(), other.points_.end());
  starts_.assign(other.starts_.begin(), other.starts_.end());
}

void Polylines::swap(Polylines& other) noexcept {
  points_.swap(other.points_);
  starts_.swap(other.starts_);
}

}  // namespace station::measure

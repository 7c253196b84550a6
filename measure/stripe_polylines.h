// Stripe centreline points and the flat container of polylines the extractors fill.
#pragma once

#include <span>
#include <vector>

namespace station::measure {

// One sub-pixel point on the stripe's centreline. Pixel coordinates follow OpenCV: the centre of
// pixel (column c, row r) is (c, r).
struct StripePoint {
  double x = 0.0;
  double y = 0.0;
  double strength = 0.0;  // estimated peak intensity over the background, DN
  double width = 0.0;     // estimated 1/e^2 full width across the stripe, px
};

// Polylines stored flat (one point array and the start of each polyline), so that clearing and
// refilling them for the next frame reuses the same memory.
class Polylines {
 public:
  void clear();
  void reserve(int points, int polylines);
  // Starts a new, empty polyline; push_back appends to the last one.
  void begin_polyline();
  void push_back(const StripePoint& p);
  // Drops the last polyline if it has fewer than `min_points` points.
  void end_polyline(int min_points = 1);

  int size() const { return static_cast<int>(starts_.size()); }
  bool empty() const { return starts_.empty(); }
  int total_points() const { return static_cast<int>(points_.size()); }
  std::span<const StripePoint> operator[](int i) const;
  std::span<StripePoint> operator[](int i);
  std::span<const StripePoint> all_points() const { return points_; }
  // Sum of the distances between consecutive points.
  double length_px(int i) const;
  void swap(Polylines& other) noexcept;
  // Copies other's points into this object's own buffers (which grow only if they must), so that
  // buffers stay with their owners instead of moving between them as with swap.
  void assign(const Polylines& other);

 private:
  std::vector<StripePoint> points_;
  std::vector<int> starts_;
};

}  // namespace station::measure

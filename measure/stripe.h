// Laser stripe types shared by the extractors: sub-pixel points, polylines, options, cleaning.
#pragma once

#include <cstdint>
#include <optional>
#include <span>
#include <string_view>
#include <vector>

#include <opencv2/core.hpp>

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

enum class StripeMethod {
  kSteger,   // Steger's curvilinear-structure detector: any direction, linked polylines
  kColumns,  // one peak per image column: fast, for near-horizontal stripes
  kRows,     // one peak per image row: fast, for near-vertical stripes
};
std::string_view to_string(StripeMethod method);
std::optional<StripeMethod> parse_stripe_method(std::string_view name);

struct StripeOptions {
  StripeMethod method = StripeMethod::kSteger;
  // Expected 1/e^2 full width of the stripe across its direction, px.
  double width_px = 3.0;
  // Steger's smoothing scale; 0 picks max(width_px / (2 sqrt 3), 1) (Steger 1998: sigma >=
  // w / (2 sqrt 3) for a bar of width w keeps a single maximum across the line).
  double sigma_px = 0.0;
  // The camera's lens blur: the sigma (px) of its Gaussian point spread function. A lens blurs a
  // curved stripe in two dimensions, which pulls its ridge towards the centre of curvature like
  // the detector's own smoothing does; Steger's curvature correction takes both out. 0.7 px is
  // the simulator's sensor and a lens of about f/8 on 5 um pixels; to measure a lens's, image a
  // sharp edge (the calibration target) and fit the edge spread.
  double psf_sigma_px = 0.7;
  // Significant bits of the frames, 8..16, or 0 to find them per frame: 8 for 8-bit frames; for
  // 16-bit frames the smallest of 10, 12, 14 and 16 bits that holds the laser-on frame's brightest
  // pixel (a Mono12 camera delivers 0..4095 in 16-bit samples). Float frames are taken as 8-bit DN.
  // Set it when the camera's depth is known: a dim frame can otherwise look shallower than it is.
  int bit_depth = 0;
  // Every level below (contrast, saturation) is in 8-bit DN, whatever the frame: it is multiplied
  // by (2^bits - 1) / 255 for the frame, so that one set of options finds the same stripe in Mono8,
  // Mono12 and Mono16 frames of one scene.
  //
  // Hysteresis on the stripe's peak over the background (after subtracting the laser-off frame):
  // points down to min_contrast_dn are linked, a polyline must reach start_contrast_dn.
  // The low threshold, 5 times the noise of a subtracted pixel, follows a stripe into the dim end
  // of the lit arc where the laser grazes the part, and the fits weight the dimmer points down
  // (docs/measurement.md, "Stripe centres", has the arc and scatter it gains). Without a laser-off
  // frame every pixel over it is searched, so ambient light above it costs time.
  double min_contrast_dn = 15.0;
  double start_contrast_dn = 60.0;
  // Raw level from which a pixel counts as saturated, 8-bit DN; 0 takes the frame's largest value,
  // 2^bits - 1 (float frames are never saturated then).
  double saturation_dn = 0.0;
  // Region searched; an empty rectangle is the whole image. Pixels outside it are never read.
  cv::Rect roi;

  // Cleaning, common to all methods.
  double min_length_px = 20.0;  // shorter polylines (specks, short reflections) are dropped
  int max_polylines = 4;        // only the longest ones are kept
  double max_gap_px = 8.0;      // polyline ends this close, pointing at each other, are joined
  double max_join_angle_deg = 30.0;
  int smooth_half_window = 6;           // points either side in the local quadratic fit
  double max_smooth_residual_px = 0.5;  // points further from it are rejected
  // Where a stripe ends its light fades over a rounded cap, and the last centre or two lean off
  // the line by up to a tenth of a pixel: this much is cut off each end of every polyline.
  double trim_ends_px = 2.0;

  // Column and row methods: largest step across the stripe between neighbouring columns (rows),
  // px per column, and how many empty columns a polyline may skip.
  double max_step_px = 2.0;
  int max_skip = 3;

  // Caps on the work of one frame, so that a frame without a stripe (noise, a lamp, a frame lit
  // all over) fails in bounded time instead of running on: when one is passed the extractor throws
  // MeasureError naming it. The station-sim cylinder (1280 x 1024) gives about 330 line candidates
  // and 3 to 5 linked polylines per camera; a stripe along the whole diagonal would give some 2000
  // candidates. Every stripe point is a candidate (Steger) or an image column or row (column
  // methods), so the points are bounded too. At these caps a frame of noise fails in well under a
  // second (a normal frame takes a few milliseconds).
  int max_candidates = 50000;
  int max_linked_polylines = 1000;
  // Pairs of polyline ends close enough to be joined: none to a handful on a real stripe.
  int max_join_candidates = 20000;
};

// Throws MeasureError naming the field if an option is out of range.
void validate(const StripeOptions& options);

struct StripeStats {
  int candidates = 0;         // line points found before linking
  int linked_polylines = 0;   // polylines formed by linking, before cleaning
  int joined = 0;             // gaps bridged
  int rejected_smooth = 0;    // points removed as far from the local fit
  int dropped_polylines = 0;  // polylines dropped as too short or beyond max_polylines
  int dropped_points = 0;     // points in those polylines
  int trimmed = 0;            // points cut off the polylines' ends
  int points = 0;             // points kept
  int bit_depth = 0;          // significant bits the levels were scaled for (0: a float frame)
};

// Background subtraction: max(on - off, 0) per pixel, as CV_32F (saturating at zero, so that
// noise in the laser-off frame never makes negative light). `off` may be empty: `on` as float.
void subtract_background(const cv::Mat& on, const cv::Mat& off, cv::Mat* out);

// Subtracts in the source depth where that is exact (8 and 16 bit, saturating at zero) and in
// float otherwise; `diff` shares `on` when there is no background. Used by the extractors.
void subtract_background_exact(const cv::Mat& on, const cv::Mat& off, cv::Mat* diff);

// How the options' 8-bit levels apply to one frame (StripeOptions::bit_depth).
struct FrameDepth {
  int bits = 8;               // significant bits; 0 for a float frame
  double dn_scale = 1.0;      // (2^bits - 1) / 255: the options' levels are multiplied by it
  double saturation = 255.0;  // raw level from which a pixel is saturated
};
// The depth of `image` (the laser-on frame, or the part of it that is searched). Throws
// MeasureError when options.bit_depth does not fit the frame: more than 8 bits for an 8-bit frame,
// or a pixel above 2^bit_depth - 1.
FrameDepth frame_depth(const StripeOptions& options, const cv::Mat& image);

// The caps of StripeOptions: throw MeasureError naming the cap, the count and what to check when
// a count passes it. `searched_fraction` < 1: the extractor stopped after that share of its search;
// `stopped_early`: linking stopped at the first polyline over the cap.
void check_candidates(const StripeOptions& options, int candidates, double searched_fraction);
void check_linked_polylines(const StripeOptions& options, int polylines, bool stopped_early);

// The ROI of the options clipped to the image; throws MeasureError if nothing is left.
cv::Rect effective_roi(const StripeOptions& options, cv::Size image_size);

// Checks an extractor's inputs: one channel, 8U, 16U or 32F, background of the same size and type.
void validate_images(const cv::Mat& image, const cv::Mat& background);

// The tiles of a background-subtracted image that hold light: a tile x tile px tile is active when
// one of its pixels reaches the threshold. Every stripe point lies in an active tile, so the
// extractors look nowhere else. The maximum over each band's rows comes from cv::max over row
// views strided by the tile height, one pass over the image.
class TileMask {
 public:
  static constexpr int kTile = 32;
  void compute(const cv::Mat& diff, double threshold);
  bool active(int tx, int ty) const { return active_[ty * tiles_x_ + tx] != 0; }
  int tiles_x() const { return tiles_x_; }
  int tiles_y() const { return tiles_y_; }

 private:
  std::vector<char> active_;
  cv::Mat row_max_;
  int tiles_x_ = 0;
  int tiles_y_ = 0;
};

// Solves the 3 x 3 symmetric positive definite system m c = r by Cholesky; false if it is not
// positive definite (a degenerate fit).
bool solve_spd3(const double m[3][3], const double r[3], double c[3]);

// A quadratic fitted across a polyline around point i, in the frame of the chord of points
// i - half .. i + half with its origin at point i (u along the chord, v = u rotated +90 degrees):
// v = c0 + c1 s + c2 s^2. Its curvature at the point is 2 c2 / (1 + c1^2)^1.5, the centre of
// curvature on the +v side when c2 > 0. False when the window has too few points.
struct LocalQuadratic {
  double ux = 1.0, uy = 0.0;
  double c0 = 0.0, c1 = 0.0, c2 = 0.0;
};
bool fit_local_quadratic(std::span<const StripePoint> line, int i, int half, bool include_self,
                         LocalQuadratic* fit);

// The cleaning every extractor ends with: joins polylines across small gaps, rejects points far
// from a local quadratic fit, drops short polylines and keeps the longest max_polylines. Holds its
// scratch buffers so that repeated calls do not allocate.
class PolylineCleaner {
 public:
  void clean(const StripeOptions& options, Polylines* lines, StripeStats* stats);

 private:
  void join(const StripeOptions& options, Polylines* lines, StripeStats* stats);
  void reject_rough(const StripeOptions& options, Polylines* lines, StripeStats* stats);
  void keep_longest(const StripeOptions& options, Polylines* lines, StripeStats* stats);
  void trim_ends(const StripeOptions& options, Polylines* lines, StripeStats* stats);

  Polylines scratch_;
  // A polyline end in the join's grid of max_gap_px cells: only ends in neighbouring cells can be
  // joined, so the search costs in proportion to the ends, not to their square.
  struct End {
    double x, y;    // the end point
    double tx, ty;  // unit tangent pointing out of the polyline
    std::int64_t cell;
    int id;  // 2 * polyline + (0 front, 1 back)
  };
  std::vector<End> ends_;
  std::vector<End> by_cell_;
  struct JoinCandidate {
    double gap;
    int end_a;  // 2 * polyline + (0 front, 1 back)
    int end_b;
  };
  std::vector<JoinCandidate> candidates_;
  std::vector<int> partner_;  // per end: the end it is joined to, or -1
  std::vector<int> group_;    // union-find over polylines
  std::vector<char> emitted_;
  std::vector<double> residual_;
  std::vector<char> keep_;
  std::vector<std::pair<double, int>> lengths_;
};

}  // namespace station::measure

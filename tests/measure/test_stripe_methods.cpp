// The table of stripe methods: names, the list of choices, extractors made by method, and the
// 3 x 3 solve of the local fits.
#include <cmath>
#include <limits>
#include <memory>
#include <set>
#include <string>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "measure/error.h"
#include "measure/stripe.h"
#include "measure/stripe_columns.h"
#include "measure/stripe_steger.h"

namespace station::measure {
namespace {

TEST(StripeMethods, NamesComeFromTheTableBothWays) {
  std::set<std::string> names;
  for (const StripeMethodInfo& m : stripe_methods()) {
    EXPECT_EQ(to_string(m.method), m.name);
    EXPECT_EQ(parse_stripe_method(m.name), m.method);
    EXPECT_FALSE(m.summary.empty()) << m.name;
    EXPECT_NE(m.make, nullptr) << m.name;
    EXPECT_EQ(find_stripe_method(m.method), &m);
    names.insert(std::string(m.name));
  }
  EXPECT_EQ(names.size(), stripe_methods().size());
  EXPECT_EQ(to_string(StripeMethod::kSteger), "steger");
  EXPECT_EQ(to_string(StripeMethod::kColumns), "columns");
  EXPECT_EQ(to_string(StripeMethod::kRows), "rows");
  EXPECT_EQ(parse_stripe_method("Steger"), std::nullopt);
  EXPECT_EQ(parse_stripe_method(""), std::nullopt);
  EXPECT_EQ(stripe_method_choices(), "steger, columns or rows");
}

TEST(StripeMethods, AnUnknownMethodIsRefusedWithTheChoices) {
  StripeOptions o;
  o.method = static_cast<StripeMethod>(17);
  EXPECT_EQ(find_stripe_method(o.method), nullptr);
  try {
    make_stripe_extractor(o);
    FAIL() << "no exception";
  } catch (const MeasureError& e) {
    EXPECT_NE(std::string(e.what()).find("choose steger, columns or rows"), std::string::npos)
        << e.what();
  }
}

// A noisy 8-bit frame with a bright line from (40, 60) to (360, 140), blurred to a 3 px stripe.
cv::Mat stripe_frame() {
  cv::Mat light(300, 400, CV_32F, cv::Scalar(20.0));
  cv::line(light, cv::Point(40, 60), cv::Point(360, 140), cv::Scalar(600.0), 1, cv::LINE_AA);
  cv::GaussianBlur(light, light, cv::Size(0, 0), 0.9);
  cv::Mat noise(light.size(), CV_32F);
  cv::randn(noise, 0.0, 2.0);
  cv::Mat out;
  cv::Mat(light + noise).convertTo(out, CV_8U);
  return out;
}

// Through the interface each method gives exactly what its class gives when called directly.
template <typename Extractor>
void expect_same_as_direct(StripeMethod method, const cv::Mat& frame) {
  StripeOptions o;
  o.method = method;
  const std::unique_ptr<StripeExtractor> made = make_stripe_extractor(o);
  ASSERT_NE(dynamic_cast<Extractor*>(made.get()), nullptr) << to_string(method);
  EXPECT_EQ(made->options().method, method);
  Extractor direct(o);
  made->prepare(frame.size(), frame.type());
  Polylines a, b;
  made->extract(frame, cv::Mat(), &a);
  direct.extract(frame, cv::Mat(), &b);
  ASSERT_GT(a.total_points(), 100) << to_string(method);
  ASSERT_EQ(a.size(), b.size());
  ASSERT_EQ(a.total_points(), b.total_points());
  for (int i = 0; i < a.total_points(); ++i) {
    EXPECT_EQ(a.all_points()[i].x, b.all_points()[i].x);
    EXPECT_EQ(a.all_points()[i].y, b.all_points()[i].y);
  }
  EXPECT_EQ(made->stats().points, direct.stats().points);
  EXPECT_EQ(made->stats().candidates, direct.stats().candidates);
}

TEST(StripeMethods, EachMethodMakesItsExtractor) {
  const cv::Mat frame = stripe_frame();
  expect_same_as_direct<StegerExtractor>(StripeMethod::kSteger, frame);
  expect_same_as_direct<ColumnExtractor>(StripeMethod::kColumns, frame);
  expect_same_as_direct<ColumnExtractor>(StripeMethod::kRows, cv::Mat(frame.t()));
}

TEST(StripeMethods, InvalidOptionsAreRefusedByTheFactory) {
  StripeOptions o;
  o.width_px = -1.0;
  for (const StripeMethodInfo& m : stripe_methods()) {
    o.method = m.method;
    EXPECT_THROW(make_stripe_extractor(o), MeasureError) << m.name;
  }
}

TEST(SolveSpd3, SolvesAndRefusesWhatIsNotPositiveDefinite) {
  Eigen::Matrix3d m;
  m << 4.0, 2.0, 0.6, 2.0, 5.0, 1.0, 0.6, 1.0, 3.0;
  const Eigen::Vector3d x(1.0, -2.0, 0.5);
  Eigen::Vector3d c;
  ASSERT_TRUE(solve_spd3(m, m * x, &c));
  EXPECT_LT((c - x).norm(), 1e-12);

  Eigen::Matrix3d singular;  // rank 2: the third row is the sum of the first two
  singular << 1.0, 2.0, 3.0, 2.0, 5.0, 7.0, 3.0, 7.0, 10.0;
  EXPECT_FALSE(solve_spd3(singular, Eigen::Vector3d::Ones(), &c));
  Eigen::Matrix3d indefinite = Eigen::Vector3d(1.0, -1.0, 1.0).asDiagonal();
  EXPECT_FALSE(solve_spd3(indefinite, Eigen::Vector3d::Ones(), &c));
  EXPECT_FALSE(solve_spd3(Eigen::Matrix3d::Zero(), Eigen::Vector3d::Ones(), &c));
  Eigen::Matrix3d not_a_number = m;
  not_a_number(0, 0) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(solve_spd3(not_a_number, Eigen::Vector3d::Ones(), &c));
  not_a_number = m;
  not_a_number(2, 1) = not_a_number(1, 2) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(solve_spd3(not_a_number, Eigen::Vector3d::Ones(), &c));
}

// Points on the parabola y = 0.5 + 0.02 x^2, symmetric about the middle one: the chord is along x,
// so the local fit there is v = 0.02 s^2 exactly. Points at only two distinct places give no fit.
TEST(LocalQuadratic, FitsAParabolaAndRefusesADegenerateWindow) {
  Polylines lines;
  for (int k = -6; k <= 6; ++k) {
    lines.push_back({static_cast<double>(k), 0.5 + 0.02 * k * k, 100.0, 3.0});
  }
  LocalQuadratic q;
  ASSERT_TRUE(fit_local_quadratic(lines[0], 6, 6, true, &q));
  EXPECT_NEAR(q.ux, 1.0, 1e-15);
  EXPECT_NEAR(q.uy, 0.0, 1e-15);
  EXPECT_NEAR(q.c0, 0.0, 1e-12);
  EXPECT_NEAR(q.c1, 0.0, 1e-12);
  EXPECT_NEAR(q.c2, 0.02, 1e-12);

  Polylines flat;
  for (int k = 0; k < 7; ++k) flat.push_back({k < 3 ? 0.0 : 1.0, 0.0, 100.0, 3.0});
  EXPECT_FALSE(fit_local_quadratic(flat[0], 3, 3, true, &q));
}

}  // namespace
}  // namespace station::measure

// The seed paper's fit: robust plane, direct ellipse (Halir-Flusser), geometric refinement.
#pragma once

#include <optional>
#include <span>

#include <Eigen/Core>

#include "calib/dlt.h"
#include "measure/fit.h"

namespace station::measure {

// An ellipse in a plane: centre, semi-axes a >= b, angle of the major axis (rad).
struct Ellipse2d {
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  double a = 0.0;
  double b = 0.0;
  double angle = 0.0;
};

// Direct least-squares ellipse: Fitzgibbon, Pilu & Fisher, "Direct least square fitting of
// ellipses", IEEE PAMI 21(5), 1999, in the numerically stable form of Halir & Flusser,
// "Numerically stable direct least squares fitting of ellipses", WSCG 1998, on centred and
// scaled coordinates. Minimises the algebraic distance under 4AC - B^2 = 1, so it always
// returns an ellipse for well-spread points; nullopt for fewer than 5 points or degenerate ones.
std::optional<Ellipse2d> fit_ellipse_direct(std::span<const Eigen::Vector2d> points);

// The parameter t of the point (a cos t, b sin t) of an axis-aligned ellipse nearest to (u, v):
// Newton's method on the orthogonality condition from the angle atan2(a v, b u), converged to
// machine precision for points near the ellipse (the case of a fit).
double ellipse_foot_parameter(double u, double v, double a, double b);
// The same as (cos t, sin t), without trigonometry: the Newton steps rotate the pair.
void ellipse_foot_point(double u, double v, double a, double b, double* cos_t, double* sin_t);
// The same by Newton steps from a nearby foot (*cos_t, *sin_t), for a point whose ellipse has moved
// a little (a fit's next evaluation): true when a few steps converge to a minimum of the distance;
// false, the pair unspecified, when the foot is too far for that (then ellipse_foot_point).
bool ellipse_foot_point_near(double u, double v, double a, double b, double* cos_t, double* sin_t);

// The paper's method (sec. 4.2): the plane through the points (fit_plane_robust), the direct
// ellipse in it as the start, then the orthogonal distances to the ellipse minimised over centre,
// semi-axes and angle under a robust loss (detail::solve_robust, ceres::TinySolver). The diameter
// is the minor axis 2b and its uncertainty comes from the 5 x 5 covariance. Invalid, with the
// reason, for too few points, collinear points, a lit arc under min_arc_deg or a failed fit.
FitResult fit_ellipse(std::span<const Eigen::Vector3d> points, const FitOptions& options);

// The same as the ellipse's FitFunction (measure/fit_models.h): of the one profile it takes.
FitResult fit_ellipse_profiles(std::span<const calib::Point3List> profiles,
                               const FitOptions& options);

}  // namespace station::measure

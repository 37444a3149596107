"""Guidance laws that turn targets into (course, surge, depth) demands for an under-actuated torpedo.

The vehicle has no sway or heave thruster: it can only point its nose (rudder), pitch (stern planes) and push
(propeller). So every horizontal target becomes a desired *course* and a surge speed, and every vertical
target a depth reference with a depth-rate feed-forward that the depth -> pitch cascade follows.
"""

from __future__ import annotations

import math

from sitl.autopilot.controllers import clamp, wrap_2pi, wrap_pi

HALF_PI = 0.5 * math.pi


def los_to_point(x: float, y: float, xt: float, yt: float) -> tuple[float, float]:
    """Line of sight to a point: (course to it, distance)."""
    dx, dy = xt - x, yt - y
    return math.atan2(dy, dx), math.hypot(dx, dy)


def los_path(x: float, y: float, x0: float, y0: float, x1: float, y1: float, lookahead: float
             ) -> tuple[float, float, float, float]:
    """Lookahead-based LOS path following along the leg p0 -> p1 (Fossen 2021, eqs. 12.53-12.56).

    pi_p = atan2(y1 - y0, x1 - x0) is the path-tangential angle, the along-track distance s and the
    cross-track error e come from rotating the position error into the path frame (eq. 12.55), and the
    desired course is chi_d = pi_p - atan(e / Delta) (eq. 12.56). Returns (chi_d, s, e, leg_length).
    """
    lx, ly = x1 - x0, y1 - y0
    leg = math.hypot(lx, ly)
    if leg < 1e-6:
        chi, _ = los_to_point(x, y, x1, y1)
        return chi, 0.0, 0.0, 0.0
    pi_p = math.atan2(ly, lx)
    c, s_ = math.cos(pi_p), math.sin(pi_p)
    ex, ey = x - x0, y - y0
    along = ex * c + ey * s_                         # eq. (12.55), first row
    cross = -ex * s_ + ey * c                        # eq. (12.55), second row
    chi_d = wrap_pi(pi_p - math.atan(cross / lookahead))   # eq. (12.56)
    return chi_d, along, cross, leg


def moving_target_guidance(x: float, y: float, xt: float, yt: float, vx: float, vy: float, lookahead: float,
                           gain: float, min_speed: float = 0.05) -> tuple[float | None, float, float, float]:
    """Track a point moving with velocity (vx, vy): path following along its track plus speed assignment.

    The target's track is the line through it along its velocity (angle chi_p). The course is the LOS law
    for that line, chi_d = chi_p - atan(e / Delta) with e the vehicle's cross-track offset (eq. 12.56), and the
    surge is the target's speed plus ``gain`` times the along-track distance by which the vehicle trails it
    (negative when ahead), so a torpedo that overshoots slows down instead of turning round. Returns
    (course or None if the target is slower than ``min_speed``, surge, along-track lag, cross-track e).
    """
    speed = math.hypot(vx, vy)
    dx, dy = xt - x, yt - y
    if speed < min_speed:
        return None, 0.0, math.hypot(dx, dy), 0.0
    chi_p = math.atan2(vy, vx)
    c, s_ = math.cos(chi_p), math.sin(chi_p)
    along = dx * c + dy * s_                         # > 0: the vehicle trails the target
    cross = dx * s_ - dy * c                         # > 0: the vehicle is right of the target's track
    chi_d = wrap_pi(chi_p - math.atan(cross / lookahead))
    return chi_d, speed + gain * along, along, cross


def orbit_course(x: float, y: float, xc: float, yc: float, radius: float, gain_dist: float
                 ) -> tuple[float, float]:
    """Clockwise orbit of (xc, yc): course = tangent + atan((d - R) / Delta) towards the circle.

    Far outside (d >> R) this points straight at the centre; on the circle it is the clockwise tangent.
    Returns (course, distance from the centre).
    """
    dx, dy = x - xc, y - yc
    d = math.hypot(dx, dy)
    if d < 1e-6:
        return 0.0, 0.0
    bearing_out = math.atan2(dy, dx)                 # from the centre to the vehicle
    chi = bearing_out + HALF_PI + math.atan((d - radius) / gain_dist)
    return wrap_pi(chi), d


def course_from_velocity(vx: float, vy: float) -> float:
    return math.atan2(vy, vx)


def heading_from_course(chi_d: float, sideslip: float) -> float:
    """Crab-angle compensation: course chi = psi + beta, so psi_d = chi_d - beta (Fossen 2021, Sec. 12.4)."""
    return wrap_2pi(chi_d - sideslip)


def approach_speed(distance: float, radius: float, cruise: float, slow: float) -> float:
    """Cruise until 3 acceptance radii from the point, then ramp down to the hold speed."""
    if distance >= 3.0 * radius:
        return cruise
    return clamp(slow + (cruise - slow) * distance / (3.0 * radius), slow, cruise)

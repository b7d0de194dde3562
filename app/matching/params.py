"""The map matcher's parameters (`app.matching.matcher.match_trip`).

They live with the matcher, which needs nothing else from the estimation; the per-trip stage
reaches them as `EstimationParams.matching` (config files keep their `[matching]` table).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class MatchParams:
    """HMM map matching (Newson & Krumm 2009)."""

    gps_sigma_m: float = 5.0
    search_radius_m: float = 35.0
    transition_beta_m: float = 5.0
    max_candidates: int = 8
    min_pass_m: float = 10.0
    min_sigma_m: float = 2.0  # a fix's reported accuracy is clipped to [min_sigma_m, max_sigma_m]
    max_sigma_m: float = 25.0
    max_backtrack_m: float = 5.0  # GNSS noise tolerated backwards along a segment between fixes
    max_transition_cost: float = 20.0  # |route - odometer| beyond this many beta: impossible
    odometer_rel_tolerance: float = 0.02  # odometer scale uncertainty, widens beta per metre
    odometer_slope_sd: float = 0.05  # prior sd of the route-per-odometer slope around 1
    odometer_slope_change_sd: float = 0.002  # sd of its drift over odometer_slope_change_per_m
    odometer_slope_change_per_m: float = 2000.0
    gnss_tau_s: float = 45.0  # correlation time of the slowly varying GNSS error
    gnss_white_sigma_m: float = 1.5  # white part of the GNSS error (the rest is correlated)
    max_end_overshoot_m: float = 12.0  # a fix this far beyond a segment's end is not on it
    lane_offset_sigma_m: float = 3.0  # prior sd of driving beside the road centreline
    # a fix farther than course_gate_offset_m from a segment whose course (GNSS bearing)
    # differs from the segment's direction of travel by more than max_course_diff_deg is not
    # on it: a car on a road off the map beside a mapped one (a parking lot's access road into
    # a corner) moves across the mapped road, not along it; within a lane or so of the centre
    # line the car may be turning in the junction itself. max_course_diff_deg = 0: no gate.
    max_course_diff_deg: float = 25.0
    course_gate_offset_m: float = 5.0
    # a chain that is one visit of one segment, all its fixes within max_end_overshoot_m of the
    # same node, is no pass: it never shows the car farther along than the GNSS error at the
    # junction (`matcher._junction_visits`). False: such chains are kept.
    drop_junction_visits: bool = True

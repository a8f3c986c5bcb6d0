"""Thresholds that several parts of the toolkit must agree on, defined once: what counts as braking,
as stopped, and as approaching. The metrics (analysis), the interaction topic (recordings), the TTC
rule and the planners' models (intersect) all read them from here."""

BRAKING_THRESHOLD = 1.0  # m/s^2: a car decelerating harder than this is braking
STOPPED_SPEED = 0.1  # m/s: a car slower than this is stopped (and approaches nothing)
CLOSING_EPS = 0.1  # m/s: a closing speed below this counts as not approaching (TTC infinite)

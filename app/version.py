"""Versions that results are keyed by."""

# Bump when the per-trip estimation or the aggregation changes its output: stored results are
# keyed by (trip, ALGORITHM_VERSION) so that every trip can be reprocessed after an upgrade.
ALGORITHM_VERSION = "2026.12.4"

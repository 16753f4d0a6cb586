"""Scan-to-map registration: a 2D scan (points in base_link) against an occupancy grid,
-> planar pose + 3 x 3 covariance + fitness. Interchangeable back ends behind one signature:

    matcher = make_matcher("field" | "icp" | "kiss", grid, **options)
    result = matcher.match(points_base, guess_xyyaw)   # MatchResult

`field` (distance-field Gauss-Newton) is the default: fastest and most accurate on the
simulated office runs (benchmarks/graph.py).
"""

from fgloc.match.base import MatchResult, ScanMatcher, scan_points_in_base
from fgloc.match.field import FieldMatcher, field_statistics
from fgloc.match.icp import KissIcpMatcher, Open3dIcpMatcher

__all__ = [
    "BACKENDS",
    "FieldMatcher",
    "KissIcpMatcher",
    "MatchResult",
    "Open3dIcpMatcher",
    "ScanMatcher",
    "field_statistics",
    "make_matcher",
    "scan_points_in_base",
]

BACKENDS = ("field", "icp", "kiss")


def make_matcher(backend: str, grid, **options) -> ScanMatcher:
    """A matcher for `grid` (OccupancyGrid) by back-end name."""
    if backend == "field":
        return FieldMatcher(grid, **options)
    if backend == "icp":
        return Open3dIcpMatcher(grid, method="point-to-point", **options)
    if backend == "kiss":
        return KissIcpMatcher(grid, **options)
    raise ValueError(f"unknown registration back end {backend!r}; one of {', '.join(BACKENDS)}")

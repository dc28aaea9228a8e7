"""The Pareto front of a speed-against-accuracy study (benchmarks/study_*.py)."""
from __future__ import annotations


def front(points) -> list[int]:
    """Indices of the (cost, error) points not dominated by another (both minimised), by increasing cost."""
    idx = []
    for i, (c, e) in enumerate(points):
        if not any((c2 <= c and e2 <= e) and (c2 < c or e2 < e) for j, (c2, e2) in enumerate(points) if j != i):
            idx.append(i)
    return sorted(idx, key=lambda i: points[i][0])

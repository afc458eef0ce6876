"""Rolling statistics of a quantity over its last N samples (count, percentiles, max): solve times and
command latencies on /diagnostics. ROS-free."""

from __future__ import annotations

import math
from collections import deque


class RollingStats:
    """The last ``n`` samples of a quantity: count, percentiles and max over that window.

    ``total`` counts every sample ever added (the window holds the newest ``n``)."""

    def __init__(self, n: int = 1000):
        self.window = deque(maxlen=int(n))
        self.total = 0

    def add(self, x: float) -> None:
        self.window.append(float(x))
        self.total += 1

    def __len__(self) -> int:
        return len(self.window)

    def clear(self) -> None:
        self.window.clear()

    @property
    def last(self) -> float | None:
        return self.window[-1] if self.window else None

    def percentile(self, q: float) -> float | None:
        """Nearest-rank percentile ``q`` (0..100) of the window, ``None`` when empty."""
        if not self.window:
            return None
        s = sorted(self.window)
        return s[min(len(s) - 1, max(0, int(math.ceil(q / 100.0 * len(s))) - 1))]

    def summary(self) -> dict:
        """``{count, p50, p95, p99, max, mean}`` of the window (``{count: 0}`` when empty)."""
        if not self.window:
            return {"count": 0}
        s = sorted(self.window)
        n = len(s)

        def rank(q):
            return s[min(n - 1, max(0, int(math.ceil(q / 100.0 * n)) - 1))]

        return {"count": n, "p50": rank(50), "p95": rank(95), "p99": rank(99), "max": s[-1],
                "mean": sum(s) / n}

    def values(self, prefix: str, scale: float = 1e3, unit: str = "ms") -> dict:
        """Diagnostics key/values ``<prefix>_p50_ms`` ... (scaled), empty when there are no samples."""
        sm = self.summary()
        if not sm["count"]:
            return {}
        return {f"{prefix}_{k}_{unit}": scale * sm[k] for k in ("p50", "p95", "p99", "max")}

"""Spatially partitioned pose keys: a robot receives from zenoh only what can be in its range.

With a range-limited topology (``topology = "disk"`` with a ``range``) Q is cut into an m x m
grid of square cells of side ``1/m <= range / 2``. A robot publishes its pose on the key of the
cell it is in (``.../pose/<cx>_<cy>/<id>``) and subscribes only to the cells that meet the disc
of radius ``range + margin`` around where it was when it last subscribed. Whenever it has moved
more than ``margin / 2`` from there it subscribes afresh around its new position.

Why that is exact: a receiver at p admits a pose sent from q when |p - q| <= range (the network
model decides, as before). While p is within ``margin / 2`` of the subscription centre c, such
a q lies within ``range + margin / 2`` of c, so its cell meets the subscribed disc: no pose the
model would admit is filtered out by the key space. The other half of the margin is slack for a
new subscription to reach the router while the robot keeps moving (a millisecond on loopback,
against the ``margin / (2 max_speed)`` seconds, 0.15 s at range 0.3 and 0.25 units/s, before
the robot could need it). Cells are at most ``range / 2`` wide so the subscribed area hugs the disc:
at range 0.3 a robot inside Q subscribes to about 0.6 of Q rather than all of it, and at range
0.2 to about 0.3; near a side of Q, less.

Without a range (full, k-nearest, graph topologies) there is one cell and every robot
subscribes to every pose.
"""

from __future__ import annotations

import math

MAX_CELLS = 64  # per side: a tiny range must not mean thousands of subscriptions


class CellGrid:
    """The partition of Q for a ``range`` (None: one cell)."""

    def __init__(self, range_: float | None):
        self.range = range_
        self.m = 1 if range_ is None else max(1, min(MAX_CELLS, math.ceil(2.0 / range_)))
        self.side = 1.0 / self.m
        self.margin = 0.0 if range_ is None else self.side / 2

    @property
    def partitioned(self) -> bool:
        return self.m > 1

    def cell(self, p) -> tuple[int, int]:
        """The cell holding ``p``; points just outside Q belong to the nearest cell."""
        return (min(self.m - 1, max(0, int(p[0] * self.m))),
                min(self.m - 1, max(0, int(p[1] * self.m))))

    def cells_near(self, c) -> set[tuple[int, int]]:
        """Every cell that meets the disc of radius ``range + margin`` around ``c``."""
        if not self.partitioned:
            return {(0, 0)}
        r = self.range + self.margin
        lo = [max(0, int((c[k] - r) * self.m)) for k in (0, 1)]
        hi = [min(self.m - 1, int((c[k] + r) * self.m)) for k in (0, 1)]
        out = set()
        for i in range(lo[0], hi[0] + 1):
            for j in range(lo[1], hi[1] + 1):
                # the cell's point nearest to c, against the radius
                nx = min(max(c[0], i * self.side), (i + 1) * self.side)
                ny = min(max(c[1], j * self.side), (j + 1) * self.side)
                if (nx - c[0]) ** 2 + (ny - c[1]) ** 2 <= r * r:
                    out.add((i, j))
        return out

    def moved_out(self, centre, p) -> bool:
        """Whether a robot subscribed around ``centre`` and now at ``p`` must subscribe again."""
        if centre is None:
            return True
        return self.partitioned and math.hypot(p[0] - centre[0], p[1] - centre[1]) > self.margin / 2

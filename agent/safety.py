"""A safety filter on each robot: the least change to its law's velocity that keeps it clear of
the neighbours it heard (``[safety] filter = "barrier"``).

A decentralised control barrier certificate, as the Robotarium's: for each neighbour j heard at
p_j, the pair is safe while h_ij = |p_i - p_j|^2 - D^2 >= 0 (D: ``safety.distance``, by default
the two radii, 2 ``swarm.radius``), and stays so if dh/dt >= -gamma h. With single integrators
dh/dt = 2 (p_i - p_j) . (u_i - u_j); each robot takes its half of each pair's constraint,

    -2 (p_i - p_j) . u_i <= gamma h_ij / 2,

and takes the u_i nearest its law's u among those that meet every one: a quadratic program in
two variables, solved exactly (:func:`nearest`). While every pair is clear (h >= 0) u = 0 meets
every constraint, so there is always an answer, within |u| of the law's u (what lets the
constraints that cannot bind be left out); a pair that overlaps already (at its widened
distance too, below) is asked to part, at a rate that grows with the overlap, every constraint
is then kept, and when they cannot all be met at once each overlapping pair asks only that it
come no closer (its right-hand side 0): the least change that makes no overlap worse.

In discrete time a robot moves for a tick of dt at the velocity chosen: the pair's h after it
is at least (1 - gamma dt) h when each robot keeps its half (the square of the step only adds),
so gamma dt must not pass 1; a late tick (dt up to three periods in robot processes) uses
min(gamma, 1 / dt). The law's u is limited to ``control.max_speed`` before the filter (the Robotarium limits
before its certificate too: the filter acts on what the robot would do), and whatever the
robot's integration scales after (the law's reach, a unicycle's turn rate) keeps every
constraint with h >= 0.

Only neighbours that can bind are handed to the QP (``agent.logic`` finds them in one pass
over its table, :func:`reach`): usually none of them is broken by the law's u, which then goes
on unchanged in a few array passes (:func:`meets`).

A unicycle (``agent.dynamics``) obeys u as the velocity of a point ahead of it, and its centre
moves at (e . u) e, e its heading. The same pairwise constraint on the centres is then the
row (a . e) e for each row a: linear in u still, the same quadratic program, u = 0 still
always meets it, and each robot's half holds whatever its neighbours' dynamics (the Robotarium
instead keeps the look-ahead points apart, which needs every neighbour's heading).

Beyond the Robotarium, whose simulator knows every robot's exact pose: a pose heard is ``age``
seconds old (``View.neighbour_ages``), and in that time its robot may have moved up to ``age x
control.max_speed``. With ``safety.age_aware = true`` each neighbour's D is widened by that
distance, so a stale or late pose costs room, not a collision.
"""

from __future__ import annotations

import math

import numpy as np

TOL = 1e-12  # a constraint met to this (in units of the velocity's scale) is met


def nearest(u0: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """The u nearest ``u0`` (2,) with ``A u <= b`` (A (m, 2), b (m,)), or None if there is none.

    Exact, by active sets: the answer is u0 itself, or its projection on the line of one
    constraint it breaks (a constraint it meets would have a negative multiplier), or the
    meeting point of two lines; the nearest of those that meet every constraint. A projection
    that meets them all is the answer (it satisfies the optimality conditions of this convex
    program, whose answer is unique), so the m^2 meeting points are made only when none does."""
    u0 = np.asarray(u0, float)
    if not len(b):
        return u0
    scale = TOL * max(1.0, float(np.abs(b).max()), float(np.abs(A).max()) * max(1.0, float(np.abs(u0).max())))

    def ok(U: np.ndarray) -> np.ndarray:
        return (U @ A.T <= b + scale).all(axis=-1)

    if ok(u0[None, :])[0]:
        return u0
    norm2 = (A * A).sum(axis=1)
    useful = norm2 > 0
    A, b, norm2 = A[useful], b[useful], norm2[useful]
    over = A @ u0 - b
    broken = over > 0
    U = u0 - (over[broken] / norm2[broken])[:, None] * A[broken]  # onto each line it breaks
    U = U[ok(U)]
    if len(U):
        return U[np.argmin(((U - u0) ** 2).sum(axis=1))]
    i, j = np.triu_indices(len(b), 1)
    det = A[i, 0] * A[j, 1] - A[i, 1] * A[j, 0]
    crossing = np.abs(det) > 1e-15
    i, j, det = i[crossing], j[crossing], det[crossing]
    # where two lines meet (Cramer's rule)
    U = np.column_stack([(b[i] * A[j, 1] - b[j] * A[i, 1]) / det, (A[i, 0] * b[j] - A[j, 0] * b[i]) / det])
    U = U[ok(U)]
    if not len(U):
        return None
    return U[np.argmin(((U - u0) ** 2).sum(axis=1))]


def barrier(u0: np.ndarray, p: np.ndarray, others: np.ndarray, ages: np.ndarray, distance: float,
            gamma: float, age_speed: float = 0.0, heading: float = math.nan,
            box: tuple[float, float, float, float] | None = None) -> np.ndarray:
    """The filtered velocity of a robot at ``p`` whose law asks ``u0``, with neighbours heard at
    ``others`` (k, 2) ``ages`` seconds ago; ``age_speed``: how fast a neighbour may have moved
    since (0: as heard, the plain barrier); ``heading``: a unicycle's (NaN: a point); ``box``:
    (lo_x, hi_x, lo_y, hi_y), the velocities that keep it inside Q over the tick (None: no
    bound), which join the constraints when a neighbour's bind: the robot's integration clips
    its step to Q, and a clipped step (pushed against a wall, it slides along it) could break
    them. Constraints that cannot bind are left out: with every pair clear the answer is
    within |u0| of u0, so a neighbour with 4 |u0| d <= gamma h / 2 (d its distance) cannot be
    touched by it; when a pair overlaps (h < 0, a widened distance's included) u = 0 no longer
    meets every constraint, the answer may be far from u0, and every constraint is kept."""
    if not len(others):
        return u0
    delta, d2, b, along = _constraints(p, others, ages, distance, gamma, age_speed, heading)
    if _met(u0, delta, b, along, heading) and _inside(u0, box):  # the usual tick, in a few passes
        return u0
    if (b < 0).any():  # a pair overlaps: u = 0 is no answer, nor is it within |u0| of u0
        binding = np.ones(len(b), dtype=bool)
    else:
        binding = 4 * math.hypot(*u0.tolist()) * np.sqrt(d2) > b
        if not binding.any():
            return u0
    b = b[binding]
    A = -2 * (along[binding, None] * np.array([math.cos(heading), math.sin(heading)])
              if along is not None else delta[binding])
    if box is not None:
        A, b = np.concatenate([A, WALLS]), np.concatenate([b, np.array(box) * [-1, 1, -1, 1]])
    u = nearest(u0, A, b)
    if u is None:  # overlapping pairs ask more than can be met: ask them only not to close in
        u = nearest(u0, A, np.maximum(b, 0.0))
    return np.zeros(2) if u is None else u  # (u = 0 meets every row then: rounding at worst)


WALLS = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])  # the rows of a box's bounds


def meets(u0: np.ndarray, p: np.ndarray, others: np.ndarray, ages: np.ndarray, distance: float,
          gamma: float, age_speed: float = 0.0, heading: float = math.nan,
          box: tuple[float, float, float, float] | None = None) -> bool:
    """Whether ``u0`` meets every constraint of :func:`barrier`, its box included (it is then
    returned as it is)."""
    if not len(others):
        return True
    delta, _, b, along = _constraints(p, others, ages, distance, gamma, age_speed, heading)
    return _met(u0, delta, b, along, heading) and _inside(u0, box)


def box(p: np.ndarray, dt: float) -> tuple[float, float, float, float]:
    """The velocities that keep a robot at ``p`` (its position, in Q) inside Q over ``dt``."""
    x, y = p.tolist()
    return -x / dt, (1.0 - x) / dt, -y / dt, (1.0 - y) / dt


def _inside(u0: np.ndarray, box: tuple[float, float, float, float] | None) -> bool:
    if box is None:
        return True
    ux, uy = u0.tolist()
    return box[0] <= ux <= box[1] and box[2] <= uy <= box[3]


def _constraints(p, others, ages, distance, gamma, age_speed, heading):
    """Each neighbour's p - p_j, its square, the right-hand side gamma h / 2, and for a
    unicycle (p - p_j) . e (its row is then -2 (that) e), else None."""
    delta = p - others
    dx, dy = delta[:, 0], delta[:, 1]
    d2 = dx * dx + dy * dy
    reach_j = distance + age_speed * np.asarray(ages, float) if age_speed else distance
    b = gamma / 2 * (d2 - reach_j * reach_j)
    along = dx * math.cos(heading) + dy * math.sin(heading) if heading == heading else None
    return delta, d2, b, along


def _met(u0, delta, b, along, heading) -> bool:
    ux, uy = u0.tolist()
    if along is not None:  # a unicycle's centre moves at (e . u) e
        lhs = -2 * (math.cos(heading) * ux + math.sin(heading) * uy) * along
    else:
        lhs = -2 * (delta[:, 0] * ux + delta[:, 1] * uy)
    return bool((lhs <= b).all())


def reach(speed: float, gamma: float, distance: float) -> float:
    """How near a neighbour kept ``distance`` away must be for a velocity of at most ``speed``
    to break its constraint: -2 d . u <= 2 speed d stays below gamma (d^2 - distance^2) / 2
    beyond the root of that quadratic. (Every constraint a robot's filtered velocity can meet
    binding lies within the reach of twice its law's speed: the answer is within that speed of
    the law's u, since u = 0 meets every constraint while all are clear.)"""
    a = 2 * speed / gamma
    return a + math.sqrt(a * a + distance * distance)


def changed(u0: np.ndarray, u: np.ndarray) -> float:
    """How much the filter changed a velocity (0: not at all)."""
    return float(math.hypot(*(np.asarray(u) - np.asarray(u0))))

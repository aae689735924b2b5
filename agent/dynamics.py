"""How a robot's commanded velocity becomes its next pose: the single integrator p' = u,
speed-limited and kept in Q (``swarm.dynamics = "single_integrator"``), or a unicycle
(``"unicycle"``).

One Euler step, at most ``max_speed`` and never longer than a control's reach (so it cannot
overshoot the point its law drives it to), clipped to Q. A robot's tick (``agent.logic``, in a
robot process and in the simulator alike) and ``swarm check-law`` take this step; one robot's
runs in plain floats with numpy's arithmetic, so it is the swarm's to the bit. The velocity
itself is a law's (``agent.control``).

The unicycle, a differential-drive body: x' = v cos(theta), y' = v sin(theta), theta' = omega
for its centre, with |v| <= ``control.max_speed`` and |omega| <= ``control.max_turn_rate``.
As on the Robotarium, a unicycle is driven through the near-identity diffeomorphism: its
*position* (what it publishes, what every law and the cost see, what the records log) is the
point ``control.look_ahead`` = l ahead of its centre, q = c + l (cos theta, sin theta), which
a unicycle can move at any velocity u exactly:

    v = cos(theta) u_x + sin(theta) u_y,    omega = (-sin(theta) u_x + cos(theta) u_y) / l

(:func:`to_unicycle`; its inverse :func:`from_unicycle`, for a law that commands (v, omega)
itself). So a law written for single integrators runs unchanged and converges as it does for
them, up to the limits; a law evaluated at the centre instead could not (Brockett's
condition: no smooth time-invariant feedback brings a unicycle's centre to a point). The body,
for collisions and the safety filter, is centred at c = q - l (cos theta, sin theta)
(:func:`centres`).

Over a tick (v, omega) is held and the centre moves exactly along its arc
(:func:`unicycle_step`). Limits scale v and omega together, by the one factor that brings both
within bounds, so the look-ahead point keeps its direction (and a safety filter's constraints,
which hold for u, hold for any shorter u: ``agent.safety``); the step never carries the
look-ahead point further than the law's reach; the position is kept in Q (at the border the
body then shifts with it, as a point robot is clipped).
"""

from __future__ import annotations

import math

import numpy as np


def integrate(p: np.ndarray, u: np.ndarray, dt: float, max_speed: float,
              reach: float | np.ndarray = math.inf) -> np.ndarray:
    """One Euler step of p' = u, at most ``max_speed`` and never longer than ``reach`` (an
    ``agent.control.Control``'s: the step then cannot overshoot), kept inside Q. Works on (2,)
    or (n, 2) with ``reach`` a scalar or (n,)."""
    if type(reach) is float and type(u) is np.ndarray and type(p) is np.ndarray \
            and u.dtype == np.float64 and u.shape == (2,) and p.shape == (2,):
        return _integrate_one(p, u, dt, max_speed, reach)  # a robot's tick, without numpy's checks
    u = np.asarray(u, float)
    if u.shape == (2,) and np.shape(p) == (2,) and np.ndim(reach) == 0:
        return _integrate_one(p, u, dt, max_speed, float(reach))
    step = np.sqrt((u * u).sum(axis=-1, keepdims=True)) * dt
    longest = np.minimum(max_speed * dt, np.asarray(reach, float)[..., None])
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(step > longest, longest / step, 1.0)
    return np.clip(p + u * scale * dt, 0.0, 1.0)


def _integrate_one(p: np.ndarray, u: np.ndarray, dt: float, max_speed: float, reach: float
                   ) -> np.ndarray:
    """:func:`integrate` of one robot in plain floats (a robot's tick calls it: numpy's
    per-call cost was ~10 us of it), with numpy's arithmetic: the same operations in the same
    order, NaN propagating through the min as in np.minimum."""
    (px, py), (ux, uy) = p.tolist(), u.tolist()
    step = math.sqrt(ux * ux + uy * uy) * dt
    cap = max_speed * dt
    longest = math.nan if cap != cap or reach != reach else min(cap, reach)  # as np.minimum
    scale = longest / step if step > longest else 1.0
    return np.array([_clip01(px + ux * scale * dt), _clip01(py + uy * scale * dt)])


def _clip01(x: float) -> float:
    """np.clip(x, 0.0, 1.0) of a float, as numpy gives it: NaN and -0.0 stay what they are."""
    x = 0.0 if x < 0.0 else x
    return 1.0 if x > 1.0 else x


def to_unicycle(u: np.ndarray, heading: float, look_ahead: float) -> tuple[float, float]:
    """(v, omega) that move the point ``look_ahead`` ahead of a unicycle at ``heading`` at
    velocity ``u`` (the near-identity diffeomorphism)."""
    c, s = math.cos(heading), math.sin(heading)
    ux, uy = float(u[0]), float(u[1])
    return c * ux + s * uy, (c * uy - s * ux) / look_ahead


def from_unicycle(v: float, omega: float, heading: float, look_ahead: float) -> np.ndarray:
    """The velocity of the look-ahead point of a unicycle at ``heading`` driven at (v, omega):
    :func:`to_unicycle`'s inverse."""
    c, s = math.cos(heading), math.sin(heading)
    w = omega * look_ahead
    return np.array([c * v - s * w, s * v + c * w])


def limited(v: float, omega: float, max_speed: float, max_turn_rate: float) -> tuple[float, float]:
    """(v, omega) scaled by the one factor that brings |v| and |omega| within their limits."""
    scale = min(1.0, max_speed / abs(v) if v else 1.0, max_turn_rate / abs(omega) if omega else 1.0)
    return v * scale, omega * scale


def unicycle_step(q: np.ndarray, heading: float, v: float, omega: float, dt: float,
                  look_ahead: float) -> tuple[np.ndarray, float]:
    """The position (the look-ahead point ``q``) and heading after ``dt`` seconds at a constant
    (v, omega): the centre moves exactly along its arc, the chord v dt sinc(omega dt / 2) at the
    mean heading (no division by a vanishing omega). The position is kept in Q, the heading
    wrapped to [-pi, pi]."""
    turn = omega * dt
    half = turn / 2
    chord = v * dt * (math.sin(half) / half if abs(half) > 1e-8 else 1.0 - half * half / 6)
    mean, after = heading + half, heading + turn
    x = float(q[0]) - look_ahead * math.cos(heading) + chord * math.cos(mean) + look_ahead * math.cos(after)
    y = float(q[1]) - look_ahead * math.sin(heading) + chord * math.sin(mean) + look_ahead * math.sin(after)
    return np.array([_clip01(x), _clip01(y)]), wrap(after)


def drive(q: np.ndarray, heading: float, u: np.ndarray, dt: float, look_ahead: float, max_speed: float,
          max_turn_rate: float, reach: float = math.inf) -> tuple[np.ndarray, float, float, float]:
    """A robot's tick as a unicycle whose look-ahead point ``q`` is asked to move at ``u``:
    never further than ``reach``, through :func:`to_unicycle` and :func:`limited`, then
    :func:`unicycle_step`; returns the position, heading, v and omega."""
    step = math.hypot(*u.tolist()) * dt
    if step > reach:
        u = u * (reach / step)
    v, omega = limited(*to_unicycle(u, heading, look_ahead), max_speed, max_turn_rate)
    q, heading = unicycle_step(q, heading, v, omega, dt, look_ahead)
    return q, heading, v, omega


def centres(points: np.ndarray, headings: np.ndarray | float, look_ahead: float) -> np.ndarray:
    """The body centres of unicycles at ``points`` (the look-ahead points, (2,) or (k, 2))
    facing ``headings``; where a heading is NaN (a point robot) the point itself."""
    if np.ndim(points) == 1:  # one robot's, in plain floats (a robot's tick)
        h = float(headings)
        if h != h:
            return np.asarray(points, float)
        return np.array([float(points[0]) - look_ahead * math.cos(h), float(points[1]) - look_ahead * math.sin(h)])
    h = np.asarray(headings, float)
    out = points - look_ahead * np.column_stack((np.cos(h), np.sin(h)))
    if math.isnan(h.sum()):  # some are points (a NaN heading): one reduction when none is
        none = np.isnan(h)
        out[none] = points[none]
    return out


def look_ahead(scenario) -> float:
    """How far ahead of their bodies a scenario's robots' positions are: ``control.look_ahead``
    for unicycles, 0 for points."""
    return scenario.control.look_ahead if scenario.swarm.dynamics == "unicycle" else 0.0


def wrap(angle: float) -> float:
    """``angle`` in [-pi, pi]."""
    return math.remainder(angle, 2 * math.pi)


def initial_headings(n: int, seed: int) -> np.ndarray:
    """The seeded start headings of a swarm of unicycles (n,), uniform in [-pi, pi), read-only:
    a stream of the run's seed of its own (spawn key (2,), apart from the start positions')."""
    h = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(2,))).uniform(-math.pi, math.pi, n)
    h.flags.writeable = False
    return h

"""Laws and densities of a user's kind, named by the tests as ``lawbook:Name`` (the tests put
this directory on PYTHONPATH, so robot processes import it as a user's package would be)."""

import math
import os

import numpy as np

from swarm_emulator.agent.laws import Paper


class Centroid:
    """Lloyd's step to the centroid of the robot's Voronoi cell among the neighbours it heard,
    with a gain from params: a plain user law that returns (u, residual)."""

    def __init__(self, params, scenario):
        self.gain = float(params.get("gain", 2.0))
        if not self.gain > 0:
            raise ValueError(f"control.params.gain: must be > 0, got {self.gain}")
        from swarm_emulator.agent import voronoi
        self._voronoi = voronoi

    def control(self, view):
        cell = self._voronoi.voronoi_cell(view.position, view.neighbour_positions)
        mass, first, _ = self._voronoi.cell_integrals(cell, view.position, view.grid.density, cost=False)
        target = first / mass if mass > 0 else view.position
        return self.gain * (target - view.position), float(np.linalg.norm(target - view.position))


class Drift:
    """Everyone drifts right at a fixed speed and has no target point (residual NaN)."""

    def __init__(self, params, scenario):
        pass

    def control(self, view):
        return np.array([0.01, 0.0]), math.nan


class Counted(Drift):
    """Drift, which appends the pid of the process building it to the file ``params.builds``:
    how many times, and where, a run builds its law."""

    def __init__(self, params, scenario):
        with open(params["builds"], "a") as fh:
            fh.write(f"{os.getpid()}\n")


class Gather:
    """Gather where the robot of the largest id stands, which most robots learn only from
    messages: a robot that knows where it is (it hears it, or was told) tells its neighbours
    where and when, the position as a numpy array; one that does not yet know stays put and
    says nothing. ``params.talk = false`` sends nothing, so only the leader's own neighbours
    can ever learn where it is. It reports how far it is from where it believes the leader is
    (once it believes anything), and how old that belief is."""

    reports = ("distance", "age")

    def __init__(self, params, scenario):
        self.talk = bool(params.get("talk", True))
        self.gain = float(params.get("gain", 2.0))
        self.leader = scenario.swarm.n_robots - 1
        self.known = None  # (where the leader is, when it was there)

    def _learn(self, view):
        heard = []
        if view.id == self.leader:
            heard.append((np.array(view.position), view.t))
        for j, p, a in zip(view.neighbour_ids, view.neighbour_positions, view.neighbour_ages):
            if j == self.leader:
                heard.append((np.array(p), view.t - a))
        for m in view.neighbour_messages:
            if m is None:
                continue
            at = m["at"]
            if not (isinstance(at, np.ndarray) and at.dtype == np.float64 and at.shape == (2,)
                    and not at.flags.writeable):
                raise TypeError(f"a position arrived as {type(at).__name__} {getattr(at, 'dtype', '')}")
            heard.append((at, m["t"]))
        if self.known is not None:
            heard.append(self.known)
        if heard:
            self.known = max(heard, key=lambda k: k[1])  # the freshest

    def control(self, view):
        self._learn(view)
        if self.known is None:
            return np.zeros(2), math.nan
        d = self.known[0] - view.position
        return self.gain * d, float(np.linalg.norm(d))

    def message(self, view):
        if not self.talk or self.known is None:
            return None
        return {"at": np.asarray(self.known[0], dtype=np.float64), "t": self.known[1]}

    def report(self, view):
        if self.known is None:
            return {}
        return {"distance": float(np.linalg.norm(self.known[0] - view.position)),
                "age": view.t - self.known[1]}


class Reporting(Drift):
    """Drift, reporting ``params.kind``: "fine" (x and a count), "nan", "text", "undeclared",
    "raise" or "list" (not a dict)."""

    reports = ("x", "n")

    def __init__(self, params, scenario):
        self.kind = params.get("kind", "fine")
        self.n = 0

    def report(self, view):
        self.n += 1
        if self.kind == "raise":
            raise ZeroDivisionError("the report divided by zero")
        return {"fine": {"x": float(view.position[0]), "n": np.int64(self.n)},
                "nan": {"x": math.nan, "n": self.n}, "text": {"x": "far", "n": self.n},
                "undeclared": {"x": 0.5, "y": 1.0}, "list": [1.0]}[self.kind]


class Sensor:
    """Stays where it is and reports what it measures of phi (``phi``); with ``params.blind``
    it does not know phi (``knows_density = False``) and, with ``params.peek``, tries to read it
    from its grid anyway."""

    senses = True
    reports = ("phi", "cells")

    def __init__(self, params, scenario):
        self.peek = bool(params.get("peek", False))

    def control(self, view):
        if self.peek:
            view.grid.weights.sum()
        return np.zeros(2), math.nan  # no target: the run goes its whole duration

    def report(self, view):
        return {"phi": view.measurement, "cells": float(len(view.grid.points))}


class BlindSensor(Sensor):
    knows_density = False


class BadReports(Drift):
    """Declares a figure whose name is not one of letters, digits and _."""

    reports = ("ok", "not ok")

    def report(self, view):
        return {}


class Chatty(Drift):
    """Drift, with a message of ``params.bytes`` zero bytes every tick (or, with
    ``params.kind = "set"``, a set, which msgpack cannot carry)."""

    def __init__(self, params, scenario):
        self.size = int(params.get("bytes", 10))
        self.kind = params.get("kind", "bytes")

    def message(self, view):
        return {1, 2} if self.kind == "set" else bytes(self.size)


class FirstNeighbour:
    """Steers towards the first neighbour listed: depends on the order neighbours come in."""

    def __init__(self, params, scenario):
        pass

    def control(self, view):
        if len(view.neighbour_ids) == 0:
            return np.zeros(2), 0.0
        d = view.neighbour_positions[0] - view.position
        return 0.1 * d, float(np.linalg.norm(d))


class Failing(Centroid):
    """Centroid's law that raises (or misbehaves, by ``params.kind``) from ``params.after_s`` on."""

    def __init__(self, params, scenario):
        super().__init__({}, scenario)
        self.after = float(params.get("after_s", 1.0))
        self.kind = params.get("kind", "raise")

    def control(self, view):
        if view.t < self.after:
            return super().control(view)
        if self.kind == "raise":
            raise ZeroDivisionError("the law divided by zero")
        if self.kind == "nan":
            return np.array([math.nan, 0.0]), 0.1
        if self.kind == "shape":
            return np.zeros(3), 0.1
        if self.kind == "speed":
            return np.array([1e12, 0.0]), 0.1
        return "nonsense"


class Recorder:
    """Keeps every view it was given (class-wide), for tests that inspect what a law sees."""

    views = []

    def __init__(self, params, scenario):
        pass

    def control(self, view):
        Recorder.views.append(view)
        return np.zeros(2), 0.0


class BrokenConstructor:
    def __init__(self, params, scenario):
        raise RuntimeError("no calibration file")

    def control(self, view):
        return np.zeros(2), 0.0


def ring(q, params):
    """A ring of mass around the centre of Q, of radius params.radius."""
    r = float(params.get("radius", 0.3))
    d = np.hypot(q[:, 0] - 0.5, q[:, 1] - 0.5)
    return np.exp(-((d - r) ** 2) / 0.005)


def negative(q, params):
    return -np.ones(len(q))


def scalar(q, params):
    return 1.0


class Sleepy(Centroid):
    """Centroid's law that takes ``params.sleep_s`` of wall-clock time per tick: a robot that
    cannot keep its schedule, without loading the machine."""

    def __init__(self, params, scenario):
        super().__init__({}, scenario)
        self.sleep_s = float(params.get("sleep_s", 0.15))

    def control(self, view):
        import time

        time.sleep(self.sleep_s)
        return super().control(view)


class Repel:
    """Pushes away from every neighbour by 1 / distance: a law that breaks (0 / 0) when a
    neighbour stands on the robot."""

    def __init__(self, params, scenario):
        pass

    def control(self, view):
        d = view.position - view.neighbour_positions
        r2 = (d * d).sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = 0.01 * (d / r2[:, None]).sum(axis=0)
        return u, math.nan


class Restless:
    """Speeds up with every call: a law with hidden state."""

    def __init__(self, params, scenario):
        self.calls = 0

    def control(self, view):
        self.calls += 1
        return np.array([0.001 * self.calls, 0.0]), math.nan


class Ascent(Paper):
    """The paper's law (mixing with control.alpha) backwards: climbs the cost it reports."""

    def control(self, view):
        c = super().control(view)
        return -c.u, c.residual


class Headcount:
    """Drives right as fast as allowed (everyone ends pinned at x = 1, still), noting each call
    (robot id, time, neighbours in view) in ``calls``; ``control_all`` answers the same step
    for robots that know the whole swarm, as the simulator's batched path asks."""

    calls: list = []

    def __init__(self, params, scenario):
        pass

    def control(self, view):
        Headcount.calls.append((view.id, round(view.t, 6), len(view.neighbour_ids)))
        return np.array([10.0, 0.0]), math.nan

    def control_all(self, positions, grid):
        return [(np.array([10.0, 0.0]), math.nan)] * len(positions)


class Spin:
    """Commands a unicycle (v, omega) = (0, 1 rad/s): it turns on the spot for ever."""

    commands = "unicycle"

    def __init__(self, params, scenario):
        pass

    def control(self, view):
        return np.array([0.0, 1.0]), math.nan

"""Control laws as classes that a scenario names, the paper's three among them.

``control.law`` is a registered name (``"mixing"``, ``"voronoi"``, ``"potential"``, and the
paper's Remark 3 as ``"estimator"``, ``agent.estimator``, and its Remark 4 as ``"adaptive"``,
``agent.adaptive``) or the path of a user's class, ``"package.module:Name"``. Either way a robot builds its law once, as
``Name(params, scenario)`` (``params``: the ``[control.params]`` table as a dict, which the law
checks itself, raising ``ValueError("control.params.KEY: ...")``; ``scenario``: the whole
resolved config), and at each control tick calls ``law.control(view)`` with a read-only
:class:`View` of what it knows. The law returns ``(u, residual)`` or an
``agent.control.Control``:

* ``u``: the velocity (2,), integrated by the robot with the speed limit and kept inside Q
  (a unicycle follows it through the near-identity map of ``agent.dynamics``); a law that
  says ``commands = "unicycle"`` in a class attribute returns (v, omega) instead, the speed
  and turn rate of a unicycle (``swarm.dynamics = "unicycle"`` only; the view's ``heading``
  and ``neighbour_headings`` say where each faces);
* ``residual``: the distance to the point the law drives the robot to, which convergence is
  judged on (``run.tolerance``); NaN when the law has no such point (the run is then never
  called converged, and the summary says why). A ``Control`` also carries ``reach``, the
  longest step that cannot overshoot that point; with a tuple only the speed limit caps it.

A law never sees zenoh, a clock or the network model: the same class runs in every robot
process of ``swarm run`` and in ``swarm sim``. Four methods are optional:

* ``message(view)``: what the robot tells its neighbours this tick, or None. It rides with the
  tick's pose, so the network model (range, loss, latency, the relay) treats it as the pose;
  a neighbour's view has it in ``neighbour_messages``, the message that came with the pose it
  holds of that neighbour (None where that pose carried none). Anything msgpack carries
  (numbers, strings, bools, bytes, lists, maps with string keys) and numpy arrays of bool, int
  or float; it arrives immutable: lists as tuples, maps as read-only mappings, arrays
  read-only of the same shape and dtype (``netmodel.wire``). One that cannot be encoded, or
  takes more than ``network.max_message_bytes``, is not sent (the pose goes alone) and the
  tick is counted as a ``message`` error;

* ``report(view) -> dict``: the law's own figures this tick, by name, for the run's records:
  each is logged per robot in trajectories.csv as ``law.NAME`` and over the alive robots in
  metrics.csv as ``law.NAME.mean`` and ``law.NAME.max`` (both backends; a sweep's row has
  ``law.NAME.final``, the last mean). The columns of those files are fixed before the run, so
  a law that reports names its figures in a class attribute ``reports``, a tuple of names of
  letters, digits and ``_``; a value that is not a finite number, or under a name it did not
  declare, is dropped and the tick counted as a ``report`` error;
A law that measures phi says so in a class attribute ``senses = True``: its view's
``measurement`` is then phi at the robot's position, with the noise of ``sensing.noise`` (NaN
for other laws, which do not pay for it). One that does not know phi says
``knows_density = False`` (which implies ``senses``): its view's ``grid`` is then the quadrature
alone (``density.Quadrature``: points and cell areas, no density nor weights), and the
measurement is all it learns phi from.

* ``cost(positions, grid) -> float``: the cost the law descends, for all robots at
  ``positions`` (n, 2). The supervisor logs it as ``H_alpha`` (without it: H_alpha of
  ``control.alpha``, the paper's cost) and ``swarm check-law`` tests the velocity against its
  finite-difference gradient;
* ``control_all(positions, grid)``: every robot's control at once when each knows every other
  (one ``Control`` or ``(u, residual)`` per row), or None. The simulator uses it for robots
  whose view is the whole swarm (an ideal full network), so it must equal what ``control``
  gives for such a view; the built-in Voronoi law has it (one tessellation for all cells), and
  the simulator also uses that one for a robot whose view gives it the same cell.

What a law returns is checked (:func:`checked`); a tick whose law raised or returned something
unusable leaves the robot where it is, counted by kind (:data:`ERROR_KINDS`).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from swarm_emulator.agent import control
from swarm_emulator.agent.adaptive import Adaptive
from swarm_emulator.agent.density import Grid
from swarm_emulator.agent.estimator import Estimator
from swarm_emulator.agent.plugins import one_line, resolve
from swarm_emulator.agent.settings import BUILTIN_LAWS
from swarm_emulator.netmodel.wire import REPORT_NAME

# How a law's tick can go wrong: it raised; it returned no (u, residual); u is not finite or the
# residual neither a distance nor NaN; |u| beyond ABSURD_SPEED.
# message: its message raised, cannot be encoded or is too large (the pose went alone);
# report: its report raised, or held something other than finite numbers under declared names.
ERROR_KINDS = ("raised", "shape", "nonfinite", "speed", "message", "report")
# A speed no control means (units of Q per second: a billion sides of Q a second), only a bug
# (a position returned for a velocity in other units, a division by a vanishing distance). Far
# above what the speed limit clips: the built-in potential field (|u| ~ gain r^-3 / 3) reaches
# it only for robots closer than (gain / 3e9)^(1/3): 2.4e-3 at the default gain of 40.
ABSURD_SPEED = 1e9


_NO_HEADINGS = np.zeros(0)
_NO_HEADINGS.flags.writeable = False


def error_key(kind: str) -> str:
    """The counter of a robot's ticks whose law failed this way."""
    return f"law_error_{kind}"


@dataclass(frozen=True, slots=True)
class View:
    """What a robot knows at a tick: its own state and the neighbours it heard from. Arrays are
    read-only; neighbours are listed in increasing id order."""

    id: int
    t: float  # seconds since the run's start
    dt: float  # seconds this tick's velocity will be integrated over
    position: np.ndarray  # (2,)
    neighbour_ids: np.ndarray  # (k,) ints
    neighbour_positions: np.ndarray  # (k, 2), as last heard
    neighbour_ages: np.ndarray  # (k,) seconds since each of those poses was sent
    grid: Grid  # the density's quadrature of Q: points, weights, density
    # the message that came with each neighbour's pose it holds, aligned with neighbour_ids
    # (None where that pose carried none: always None where no law sends any)
    neighbour_messages: tuple = ()
    # phi at its own position, with the noise of sensing.noise, for a law that senses (NaN
    # for others); for one that does not know phi, its grid a density.Quadrature, all it has
    measurement: float = math.nan
    # its heading in radians (swarm.dynamics = "unicycle"; NaN for a point), and each
    # neighbour's, as last heard (aligned with neighbour_ids; NaN for points)
    heading: float = math.nan
    neighbour_headings: np.ndarray = dataclasses.field(default_factory=lambda: _NO_HEADINGS)


class Law(Protocol):
    """The protocol a control law follows (see the module docstring for the optional methods)."""

    def __init__(self, params: dict[str, Any], scenario: Any) -> None: ...

    def control(self, view: View) -> control.Control | tuple[Any, float]: ...


class LawOutputError(ValueError):
    """What a law returned cannot drive a robot; ``kind`` is one of :data:`ERROR_KINDS`."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


def checked(out: Any) -> control.Control:
    """A law's return value as a :class:`control.Control`, or :class:`LawOutputError`. (On
    every tick of every robot: plain floats, and a valid Control is returned as it is.)"""
    whole = isinstance(out, control.Control)
    if whole:
        u, residual = out.u, out.residual
    else:
        try:
            u, residual = out
        except (TypeError, ValueError):
            raise LawOutputError("shape", f"returned {type(out).__name__}, not (u, residual)") from None
    try:
        u = np.asarray(u, dtype=float)
        residual = float(residual)
    except (TypeError, ValueError) as exc:
        raise LawOutputError("shape", f"returned no (u, residual) of numbers ({one_line(exc)})") from None
    if u.shape != (2,):
        raise LawOutputError("shape", f"returned u of shape {u.shape}, not (2,)")
    ux, uy = u.tolist()
    if not (math.isfinite(ux) and math.isfinite(uy)
            and (residual != residual or 0 <= residual < math.inf)):
        raise LawOutputError("nonfinite", f"returned u = {[ux, uy]}, residual = {residual}")
    speed = math.hypot(ux, uy)
    if speed > ABSURD_SPEED:
        raise LawOutputError("speed", f"returned a speed of {speed:.3g} (more than {ABSURD_SPEED:g})")
    if not whole:
        return control.Control(u, math.nan, np.full(2, np.nan), residual, math.inf)
    try:
        reach = float(out.reach)
    except (TypeError, ValueError):
        raise LawOutputError("shape", f"returned a Control whose reach is {out.reach!r}") from None
    if u is out.u and reach >= 0:  # as the built-in laws return it
        return out
    reach = reach if reach >= 0 else math.inf  # NaN or negative: none
    return control.Control(u, out.mass, out.centroid, residual, reach)


# ---- the paper's laws ----------------------------------------------------------------------


class Paper:
    """The paper's laws through the protocol: H_alpha's gradient (``"mixing"``), the Voronoi
    controller (``"voronoi"``, alpha = -inf) and the potential field (``"potential"``). Their
    settings are ``control.alpha``, ``gain``, ``step`` and ``prior_w``, not params. A user's
    subclass (``control.law = "package.module:Sub"``) is built on the law ``base`` names."""

    base = "mixing"

    def __init__(self, params: dict[str, Any], scenario: Any):
        name = scenario.control.law if scenario.control.law in BUILTIN_LAWS else self.base
        if params:
            raise ValueError(f"control.params.{next(iter(params))}: the built-in law {name!r} "
                             "takes no params (its settings are control.alpha, gain, step and "
                             "prior_w)")
        self.law = control.law_from_config(dataclasses.replace(scenario.control, law=name))

    def control(self, view: View) -> control.Control:
        ids, others = view.neighbour_ids, view.neighbour_positions
        listed = ids.tolist()  # (a few: in Python, spared numpy's per-call cost)
        if any(a >= b for a, b in zip(listed, listed[1:])):  # a caller listed them out of order
            order = np.argsort(ids, kind="stable")
            ids, others = ids[order], others[order]
            listed = ids.tolist()
        # how many have lower ids: a robot standing on another splits their cell by id
        before = bisect.bisect_left(listed, view.id)
        return control.robot_control(view.position, others, self.law, view.grid, before)

    def cost(self, positions: np.ndarray, grid: Grid) -> float:
        return control.cost(positions, self.law, grid)


class Voronoi(Paper):
    """The Voronoi law, which also offers every cell's control from one tessellation."""

    def control_all(self, positions: np.ndarray, grid: Grid) -> list[control.Control]:
        return control.full_knowledge_controls(positions, self.law, grid)


def _paper(params: dict[str, Any], scenario: Any) -> Paper:
    kind = Voronoi if control.law_from_config(scenario.control).voronoi else Paper
    return kind(params, scenario)


REGISTERED: dict[str, Callable[[dict[str, Any], Any], Any]] = {
    **{name: _paper for name in BUILTIN_LAWS}, "estimator": Estimator, "adaptive": Adaptive}


# ---- building a scenario's law ---------------------------------------------------------------


def law_class(name: str) -> Callable[[dict[str, Any], Any], Any]:
    """What builds the law ``name`` (a registered name, or a path ``package.module:Name``)."""
    if name in REGISTERED:
        return REGISTERED[name]
    cls = resolve(name, "control.law")
    if not isinstance(cls, type) or not callable(getattr(cls, "control", None)):
        raise ValueError(f"control.law: {name!r} is not a law (a class with a control(view) "
                         f"method), got {type(cls).__name__}")
    return cls


def make_law(scenario: Any) -> Any:
    """``Name(params, scenario)`` for the scenario's ``control.law``; anything its constructor
    raises is one ValueError line naming the path (a ``control.params.KEY: ...`` message of the
    law's own is kept as it is), as is a ``reports`` that is not a tuple of names."""
    name = scenario.control.law
    build = law_class(name)
    try:
        law = build(dict(scenario.control.params), scenario)
    except Exception as exc:  # user code: whatever it raises
        text = str(exc).strip().splitlines()
        if isinstance(exc, ValueError) and text and text[0].startswith("control.params."):
            raise ValueError(text[0] if name in REGISTERED else f"{text[0]} ({name})") from None
        raise ValueError(f"control.law: {name}(params, scenario) raised {one_line(exc)}") from None
    report_names(law)  # a malformed ``reports`` is refused here, before anything starts
    drives = commands(law)  # ... and a ``commands`` the robots cannot obey
    if drives == "unicycle" and scenario.swarm.dynamics != "unicycle":
        raise ValueError(f'control.law: {name} commands (v, omega) (commands = "unicycle"), '
                         f'which needs swarm.dynamics = "unicycle", not {scenario.swarm.dynamics!r}')
    return law


COMMANDS = ("velocity", "unicycle")  # what a law's u is (its class attribute ``commands``)


def commands(law: Any) -> str:
    """What a law's ``u`` is: "velocity" (the default) or "unicycle", (v, omega); a
    ValueError for anything else."""
    what = getattr(law, "commands", "velocity")
    if what not in COMMANDS:
        raise ValueError(f'control.law: commands: expected "velocity" or "unicycle", got {what!r}')
    return what


def report_names(law: Any) -> tuple[str, ...]:
    """The figures a law (or its class) reports (its ``reports``: () without), or a ValueError
    naming the one that is not a name of letters, digits and ``_``."""
    names = getattr(law, "reports", ())
    if not callable(getattr(law, "report", None)):
        return ()
    if isinstance(names, str) or not isinstance(names, (tuple, list)):
        raise ValueError(f"control.law: reports: expected a tuple of names, got {names!r}")
    for name in names:
        if not (isinstance(name, str) and REPORT_NAME.fullmatch(name)):
            raise ValueError(f"control.law: reports: {name!r} is not a name of letters, digits and _")
    if len(set(names)) != len(names):
        raise ValueError(f"control.law: reports: {list(names)} names one figure twice")
    return tuple(names)


def scenario_cost(law: Any, scenario: Any) -> Callable[[np.ndarray, Grid], float]:
    """The cost a supervisor logs: the law's own, or H_alpha of ``control.alpha``."""
    if callable(getattr(law, "cost", None)):
        return law.cost
    alpha = scenario.control.alpha
    mixing = control.Law("mixing", alpha=alpha, prior_w=scenario.control.prior_w)
    return lambda positions, grid: control.cost(positions, mixing, grid)

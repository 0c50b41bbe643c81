"""Scenario files: vehicles, poses, obstacles and options, validated, as arrays.

A :class:`Scenario` is the host-side description of one swarm planning problem,
read from a TOML or JSON file (format: ``docs/scenario_format.md``) and turned into
the fixed-capacity array form :class:`~phjax.planning._problem.SwarmProblem` by
:meth:`Scenario.to_problem` (one swarm) or :func:`stack_problems` (many swarms,
one leading batch axis, common capacities).

These dataclasses hold Python floats, tuples and strings, not arrays: they are
configuration, never traced, so they are plain frozen dataclasses rather than
registered pytrees (the pytree is :class:`SwarmProblem`).

Every validation failure raises :class:`ScenarioError` with ONE line
``"<source>: <field path>: <problem>"``, e.g.
``"swarm.toml: vehicles[1].start.heading_deg: expected a number, got str 'north'"``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .._numerics import default_float
from ._problem import OBSTACLE_BALL, OBSTACLE_BOX, SwarmProblem

__all__ = [
    "Obstacle",
    "Pose",
    "Scenario",
    "ScenarioError",
    "ScenarioOptions",
    "Vehicle",
    "builtin_scenario",
    "list_builtin_scenarios",
    "load_scenario",
    "stack_problems",
]

_BOUND_KEYS = ("max_curvature", "max_torsion", "safety_radius", "speed")
_TOP_KEYS = ("name", "dimension", "defaults", "vehicles", "obstacles", "options")
#: Sections read by other parts of phjax (avoidance, tracking, the mission): kept
#: as parsed tables in :attr:`Scenario.sections` and validated by their readers
#: (``[cameras]`` eagerly, here: :func:`phjax.planning.parse_cameras`).
SECTION_KEYS = ("cameras", "popups", "target", "tracking", "mission")
_VEHICLE_KEYS = ("name", "start", "goal", *_BOUND_KEYS)
_POSE_KEYS = ("position", "heading_deg", "climb_deg", "direction")
_OPTION_KEYS = ("equal_length", "enclosing_ball", "max_segments", "seed")
_BALL_KINDS = {2: "circle", 3: "sphere"}
_MAX_SEED = 2**31 - 1  # the planner's seed is an int32
#: Largest accepted coordinate magnitude (positions, corners, centres) [m].
COORDINATE_LIMIT = 1.0e7
#: Accepted ranges of the per-vehicle bounds (inclusive), in SI units.
BOUND_RANGES = {
    "max_curvature": (1.0e-6, 1.0e3),
    "max_torsion": (1.0e-6, 1.0e3),
    "safety_radius": (1.0e-3, 1.0e5),
    "speed": (1.0e-2, 1.0e4),
}


class ScenarioError(ValueError):
    """A scenario is invalid; the message is one line ``source: field: problem``."""

    def __init__(self, source: str, field: str, problem: str):
        self.source, self.field, self.problem = source, field, problem
        msg = f"{source}: {field}: {problem}" if field else f"{source}: {problem}"
        super().__init__(" ".join(msg.split("\n")))


# --------------------------------------------------------------------------- types


def _unit(v: Sequence[float], what: str) -> tuple[float, ...]:
    a = np.asarray(v, dtype=float)
    scale = float(np.max(np.abs(a))) if a.size else 0.0
    if not np.isfinite(scale) or scale == 0.0:
        raise ValueError(f"{what} must be a finite non-zero vector, got {a.tolist()}")
    if abs(float(np.linalg.norm(a / scale)) * scale - 1.0) <= 4 * np.finfo(float).eps:
        return tuple(float(x) for x in a)  # already unit: keep the bits (round trip)
    b = a / scale  # no overflow or underflow for huge or tiny vectors
    return tuple(float(x) for x in b / np.linalg.norm(b))


@dataclasses.dataclass(frozen=True)
class Pose:
    """A position and a unit flight direction.

    Attributes:
        position: ``(dim,)`` [m].
        direction: unit tangent ``(dim,)``; normalised on construction.
    """

    position: tuple[float, ...]
    direction: tuple[float, ...]

    def __post_init__(self):
        pos = tuple(float(x) for x in self.position)
        if len(pos) not in (2, 3) or len(self.direction) != len(pos):
            raise ValueError(
                f"position and direction must both have 2 or 3 entries, got "
                f"{len(pos)} and {len(self.direction)}"
            )
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "direction", _unit(self.direction, "direction"))

    @property
    def dim(self) -> int:
        return len(self.position)

    @classmethod
    def from_heading(
        cls,
        position: Sequence[float],
        heading_deg: float,
        climb_deg: float | None = None,
    ) -> Pose:
        """Pose from a heading (azimuth from +x in the xy plane, degrees) and, in 3D,
        a climb angle (above the xy plane, degrees; ``None`` means level, 0).

        A 2-entry ``position`` gives a planar pose (``climb_deg`` must be None).
        """
        h = math.radians(heading_deg)
        if len(position) == 2:
            if climb_deg is not None:
                raise ValueError("climb_deg is only meaningful for 3D poses")
            return cls(tuple(position), (math.cos(h), math.sin(h)))
        c = math.radians(0.0 if climb_deg is None else climb_deg)
        d = (math.cos(c) * math.cos(h), math.cos(c) * math.sin(h), math.sin(c))
        return cls(tuple(position), d)

    @classmethod
    def from_direction(cls, position: Sequence[float], direction: Sequence[float]):
        """Pose from a direction vector of any non-zero length (normalised)."""
        return cls(tuple(position), tuple(direction))

    @property
    def heading_deg(self) -> float:
        """Azimuth of the direction from +x in the xy plane, degrees."""
        return math.degrees(math.atan2(self.direction[1], self.direction[0]))

    @property
    def climb_deg(self) -> float:
        """Angle of the direction above the xy plane, degrees (0 in 2D)."""
        if self.dim == 2:
            return 0.0
        return math.degrees(math.asin(max(-1.0, min(1.0, self.direction[2]))))


@dataclasses.dataclass(frozen=True)
class Vehicle:
    """One UAV: poses and kinematic limits.

    Attributes:
        name: unique within the scenario.
        start: start :class:`Pose`.
        goal: goal :class:`Pose`.
        max_curvature: kappa_max [1/m], > 0.
        max_torsion: tau_max [1/m], > 0; ``inf`` when unbounded (2D scenarios).
        safety_radius: Rs [m], > 0; two vehicles keep ``Rs_i + Rs_j`` apart and a
            vehicle keeps ``Rs`` from every obstacle surface.
        speed: airspeed V [m/s], > 0.
    """

    name: str
    start: Pose
    goal: Pose
    max_curvature: float
    max_torsion: float
    safety_radius: float
    speed: float


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """A known obstacle with exact geometry.

    Attributes:
        kind: ``"circle"`` (2D), ``"sphere"`` (3D) or ``"box"`` (axis-aligned
            rectangle in 2D, box in 3D).
        center: ball centre ``(dim,)`` (balls only, else None).
        radius: ball radius [m] (balls only, else None).
        min: box min corner ``(dim,)`` (boxes only, else None).
        max: box max corner ``(dim,)`` (boxes only, else None).
    """

    kind: str
    center: tuple[float, ...] | None = None
    radius: float | None = None
    min: tuple[float, ...] | None = None
    max: tuple[float, ...] | None = None

    def __post_init__(self):
        if self.kind in ("circle", "sphere"):
            if self.center is None or self.radius is None:
                raise ValueError(f"a {self.kind} needs center and radius")
            object.__setattr__(self, "center", tuple(float(x) for x in self.center))
            object.__setattr__(self, "radius", float(self.radius))
        elif self.kind == "box":
            if self.min is None or self.max is None:
                raise ValueError("a box needs min and max")
            object.__setattr__(self, "min", tuple(float(x) for x in self.min))
            object.__setattr__(self, "max", tuple(float(x) for x in self.max))
        else:
            raise ValueError(f"unknown obstacle kind {self.kind!r}")

    @property
    def dim(self) -> int:
        return len(self.center if self.is_ball else self.min)

    @property
    def is_ball(self) -> bool:
        return self.kind != "box"

    def distance(self, point: Sequence[float]) -> float:
        """Exact Euclidean distance from ``point`` to the obstacle (0 inside)."""
        p = np.asarray(point, dtype=float)
        if self.is_ball:
            return max(0.0, float(np.linalg.norm(p - self.center)) - self.radius)
        lo, hi = np.asarray(self.min), np.asarray(self.max)
        return float(np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0)))

    def enclosing_ball(self) -> Obstacle:
        """The thesis' conservative enclosing circle/sphere (boxes; balls unchanged):
        centre at the box centre, radius the half-diagonal."""
        if self.is_ball:
            return self
        lo, hi = np.asarray(self.min), np.asarray(self.max)
        kind = _BALL_KINDS[len(lo)]
        return Obstacle(
            kind, center=tuple((lo + hi) / 2), radius=float(np.linalg.norm(hi - lo) / 2)
        )


@dataclasses.dataclass(frozen=True)
class ScenarioOptions:
    """Planning options of a scenario.

    Attributes:
        equal_length: demand simultaneous arrival (equal flight times).
        enclosing_ball: replace every box by its enclosing circle/sphere (the
            thesis' conservative model) in :meth:`Scenario.to_problem`.
        max_segments: most PH quintic segments per vehicle the planner may chain
            through intermediate poses (1 = a single segment).
        seed: random seed for the planner's initialisation.
    """

    equal_length: bool = True
    enclosing_ball: bool = False
    max_segments: int = 3
    seed: int = 0


# ------------------------------------------------------------------------ Scenario


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A swarm planning problem as read from a scenario file.

    Attributes:
        name: scenario name.
        dimension: 2 or 3.
        vehicles: tuple of :class:`Vehicle` (at least one).
        obstacles: tuple of :class:`Obstacle`.
        options: :class:`ScenarioOptions`.
        sections: the other parts' sections (``cameras``, ``popups``,
            ``target``, ``tracking``, ``mission``) as parsed tables, keyed by
            name; each is validated by the part that reads it.
    """

    name: str
    dimension: int
    vehicles: tuple[Vehicle, ...]
    obstacles: tuple[Obstacle, ...] = ()
    options: ScenarioOptions = dataclasses.field(default_factory=ScenarioOptions)
    sections: Mapping = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "sections", dict(self.sections))
        object.__setattr__(self, "vehicles", tuple(self.vehicles))
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        if self.dimension not in (2, 3):
            raise ValueError(f"dimension must be 2 or 3, got {self.dimension!r}")

    @property
    def num_vehicles(self) -> int:
        return len(self.vehicles)

    @property
    def vehicle_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.vehicles)

    # ---------------------------------------------------------------- dict I/O
    @classmethod
    def from_dict(cls, data: Mapping, *, source: str = "<dict>") -> Scenario:
        """Build and validate a scenario from the file structure.

        Raises:
            ScenarioError: one line naming ``source``, the field and the problem.
        """
        return _parse(data, source)

    def to_dict(self) -> dict:
        """The file structure (``Scenario.from_dict(s.to_dict()) == s``).

        Directions are written as unit ``direction`` vectors; bounds shared by all
        vehicles go to ``defaults``.
        """
        d: dict = {"name": self.name, "dimension": self.dimension}
        defaults = {}
        for key in _BOUND_KEYS:
            values = {getattr(v, key) for v in self.vehicles}
            if len(values) == 1 and not (key == "max_torsion" and self.dimension == 2):
                defaults[key] = values.pop()
        d["defaults"] = defaults
        vehicles = []
        for v in self.vehicles:
            vd = {"name": v.name}
            for which in ("start", "goal"):
                pose = getattr(v, which)
                vd[which] = {
                    "position": list(pose.position),
                    "direction": list(pose.direction),
                }
            for key in _BOUND_KEYS:
                value = getattr(v, key)
                if key in defaults or (key == "max_torsion" and math.isinf(value)):
                    continue
                vd[key] = value
            vehicles.append(vd)
        d["vehicles"] = vehicles
        obstacles = []
        for o in self.obstacles:
            if o.is_ball:
                obstacles.append(
                    {"kind": o.kind, "center": list(o.center), "radius": o.radius}
                )
            else:
                obstacles.append(
                    {"kind": "box", "min": list(o.min), "max": list(o.max)}
                )
        d["obstacles"] = obstacles
        d["options"] = dataclasses.asdict(self.options)
        for key in SECTION_KEYS:
            if key in self.sections:
                d[key] = self.sections[key]
        return d

    def to_json(self, *, indent: int | None = 2) -> str:
        """The scenario as JSON text (same structure as the TOML file)."""
        return json.dumps(self.to_dict(), indent=indent)

    def to_toml(self) -> str:
        """The scenario as TOML text (readable back by :func:`load_scenario`)."""
        return _to_toml(self.to_dict())

    # ---------------------------------------------------------------- arrays
    def to_problem(
        self,
        *,
        agent_capacity: int | None = None,
        obstacle_capacity: int | None = None,
        dtype=None,
    ) -> SwarmProblem:
        """The fixed-capacity array form consumed by the jitted planner.

        Padding agents (``agent_mask`` False) fly a unit straight segment from the
        origin along +x with unit bounds; padding obstacles (``obstacle_mask``
        False) are zero-radius balls at the origin. With
        ``options.enclosing_ball`` every box becomes its enclosing ball.

        Args:
            agent_capacity: A, at least the number of vehicles (default: exactly).
            obstacle_capacity: O, at least the number of obstacles (default: the
                number of obstacles, at least 1 so reductions are never empty).
            dtype: float dtype of the float leaves (default: JAX's default float,
                float64 with x64 enabled).

        Returns:
            :class:`SwarmProblem` with no batch axes.
        """
        a, o = _capacities([self], agent_capacity, obstacle_capacity)
        dtype = np.dtype(default_float() if dtype is None else dtype)
        arrays = _problem_arrays([self], a, o, dtype)
        return _to_jax({k: v[0] for k, v in arrays.items()})

    # ---------------------------------------------------------------- motion
    def transformed(self, rotation, translation) -> Scenario:
        """The scenario after the rigid motion ``x -> rotation @ x + translation``.

        Args:
            rotation: proper rotation ``(dim, dim)`` (orthonormal, det +1). With
                boxes present it must map axes to axes (a signed permutation, e.g.
                multiples of 90 degrees), since boxes stay axis-aligned.
            translation: ``(dim,)``.

        Raises:
            ValueError: for a non-rotation, a wrong shape, or a general rotation
                of a scenario with boxes.
        """
        n = self.dimension
        r = np.asarray(rotation, dtype=float)
        t = np.asarray(translation, dtype=float)
        if r.shape != (n, n) or t.shape != (n,):
            raise ValueError(
                f"`rotation` must have shape {(n, n)} and `translation` {(n,)}, got "
                f"{r.shape} and {t.shape}"
            )
        if not np.allclose(r @ r.T, np.eye(n), atol=1e-9) or np.linalg.det(r) < 0:
            raise ValueError(f"`rotation` must be a proper rotation, got {r.tolist()}")
        has_box = any(not ob.is_ball for ob in self.obstacles)
        if has_box:
            rounded = np.round(r)
            if not np.allclose(r, rounded, atol=1e-9):
                raise ValueError(
                    "`rotation` must map axes to axes (boxes stay axis-aligned), got "
                    f"{r.tolist()}"
                )
            r = rounded

        def point(p):
            return tuple(float(x) for x in r @ np.asarray(p) + t)

        def pose(p: Pose) -> Pose:
            return Pose(point(p.position), tuple(float(x) for x in r @ p.direction))

        vehicles = tuple(
            dataclasses.replace(v, start=pose(v.start), goal=pose(v.goal))
            for v in self.vehicles
        )
        obstacles = []
        for ob in self.obstacles:
            if ob.is_ball:
                obstacles.append(dataclasses.replace(ob, center=point(ob.center)))
            else:
                a, b = np.asarray(point(ob.min)), np.asarray(point(ob.max))
                obstacles.append(
                    Obstacle(
                        "box", min=tuple(np.minimum(a, b)), max=tuple(np.maximum(a, b))
                    )
                )
        return dataclasses.replace(self, vehicles=vehicles, obstacles=tuple(obstacles))

    def validate(self, *, source: str = "<Scenario>") -> Scenario:
        """Check the geometric rules (see ``docs/scenario_format.md``); return self.

        Raises:
            ScenarioError: naming ``source``, the field and the problem.
        """
        _check_geometry(self, source)
        return self


# ------------------------------------------------------------------ array building


def _capacities(scenarios, agent_capacity, obstacle_capacity):
    n_a = max(s.num_vehicles for s in scenarios)
    n_o = max(len(s.obstacles) for s in scenarios)
    a = n_a if agent_capacity is None else int(agent_capacity)
    o = max(n_o, 1) if obstacle_capacity is None else int(obstacle_capacity)
    if a < n_a:
        raise ValueError(
            f"`agent_capacity` must be at least the number of vehicles {n_a}, got {a}"
        )
    if o < n_o or o < 0:
        raise ValueError(
            f"`obstacle_capacity` must be at least the number of obstacles {n_o}, "
            f"got {o}"
        )
    return a, o


def _problem_arrays(scenarios, a: int, o: int, dtype) -> dict[str, np.ndarray]:
    """NumPy leaves of the batched :class:`SwarmProblem` (leading swarm axis).

    Filled by one fancy-indexed assignment per field (no per-scenario arrays), so
    stacking 10^4 swarms takes milliseconds, not seconds.
    """
    nb = len(scenarios)
    n = scenarios[0].dimension
    ex = np.zeros(n)
    ex[0] = 1.0
    # padding: a unit straight segment from the origin along +x, unit bounds
    start = np.zeros((nb, a, n))
    goal = np.broadcast_to(ex, (nb, a, n)).copy()
    sdir, gdir = goal.copy(), goal.copy()
    bounds = {k: np.ones((nb, a)) for k in _BOUND_KEYS}
    vb, vi, vals = [], [], {k: [] for k in ("p0", "p1", "d0", "d1", *_BOUND_KEYS)}
    ob_b, ob_j, ob_kind, ob_c, ob_r, ob_lo, ob_hi = [], [], [], [], [], [], []
    for b, s in enumerate(scenarios):
        for i, v in enumerate(s.vehicles):
            vb.append(b)
            vi.append(i)
            vals["p0"].append(v.start.position)
            vals["p1"].append(v.goal.position)
            vals["d0"].append(v.start.direction)
            vals["d1"].append(v.goal.direction)
            for k in _BOUND_KEYS:
                vals[k].append(getattr(v, k))
        obstacles = s.obstacles
        if s.options.enclosing_ball:
            obstacles = tuple(ob.enclosing_ball() for ob in obstacles)
        for j, ob in enumerate(obstacles):
            ob_b.append(b)
            ob_j.append(j)
            if ob.is_ball:
                c = np.asarray(ob.center)
                ob_kind.append(OBSTACLE_BALL)
                ob_c.append(c)
                ob_r.append(ob.radius)
                ob_lo.append(c - ob.radius)
                ob_hi.append(c + ob.radius)
            else:
                lo, hi = np.asarray(ob.min), np.asarray(ob.max)
                ob_kind.append(OBSTACLE_BOX)
                ob_c.append((lo + hi) / 2)
                ob_r.append(0.0)
                ob_lo.append(lo)
                ob_hi.append(hi)
    idx = (np.asarray(vb, dtype=int), np.asarray(vi, dtype=int))
    start[idx], goal[idx] = vals["p0"], vals["p1"]
    sdir[idx], gdir[idx] = vals["d0"], vals["d1"]
    for k in _BOUND_KEYS:
        bounds[k][idx] = vals[k]
    if n == 2:
        bounds["max_torsion"][:] = np.inf
    agent_mask = np.zeros((nb, a), dtype=bool)
    agent_mask[idx] = True

    kind = np.full((nb, o), OBSTACLE_BALL, dtype=np.int32)
    center = np.zeros((nb, o, n))
    radius = np.zeros((nb, o))
    lo_arr = np.zeros((nb, o, n))
    hi_arr = np.zeros((nb, o, n))
    obstacle_mask = np.zeros((nb, o), dtype=bool)
    if ob_b:
        oidx = (np.asarray(ob_b, dtype=int), np.asarray(ob_j, dtype=int))
        kind[oidx] = ob_kind
        center[oidx], radius[oidx] = ob_c, ob_r
        lo_arr[oidx], hi_arr[oidx] = ob_lo, ob_hi
        obstacle_mask[oidx] = True

    def f(x):
        return np.asarray(x, dtype=dtype)

    return dict(
        start=f(start),
        goal=f(goal),
        start_direction=f(sdir),
        goal_direction=f(gdir),
        max_curvature=f(bounds["max_curvature"]),
        max_torsion=f(bounds["max_torsion"]),
        safety_radius=f(bounds["safety_radius"]),
        speed=f(bounds["speed"]),
        agent_mask=agent_mask,
        obstacle_kind=kind,
        obstacle_center=f(center),
        obstacle_radius=f(radius),
        obstacle_lo=f(lo_arr),
        obstacle_hi=f(hi_arr),
        obstacle_mask=obstacle_mask,
        equal_length=np.asarray([bool(s.options.equal_length) for s in scenarios]),
    )


def _to_jax(arrays: dict[str, np.ndarray]) -> SwarmProblem:
    return SwarmProblem(**{k: jnp.asarray(v) for k, v in arrays.items()})


def stack_problems(
    scenarios: Sequence[Scenario],
    *,
    agent_capacity: int | None = None,
    obstacle_capacity: int | None = None,
    dtype=None,
) -> SwarmProblem:
    """Many scenarios as one batched :class:`SwarmProblem` with common capacities.

    Args:
        scenarios: at least one scenario, all of the same dimension.
        agent_capacity: A (default: the largest swarm).
        obstacle_capacity: O (default: the most obstacles, at least 1).
        dtype: float dtype (default: JAX's default float).

    Returns:
        :class:`SwarmProblem` whose leaves have a leading axis of
        ``len(scenarios)``; entry ``b`` equals
        ``scenarios[b].to_problem(agent_capacity=A, obstacle_capacity=O)``.

    Raises:
        ValueError: for an empty sequence, mixed dimensions or too small
            capacities.
    """
    scenarios = list(scenarios)
    if not scenarios:
        raise ValueError("`scenarios` must hold at least one scenario, got none")
    dims = {s.dimension for s in scenarios}
    if len(dims) != 1:
        first = scenarios[0].dimension
        b = next(i for i, s in enumerate(scenarios) if s.dimension != first)
        raise ValueError(
            f"`scenarios` must share one dimension, got {first} at index 0 and "
            f"{scenarios[b].dimension} at index {b}"
        )
    a, o = _capacities(scenarios, agent_capacity, obstacle_capacity)
    dtype = np.dtype(default_float() if dtype is None else dtype)
    return _to_jax(_problem_arrays(scenarios, a, o, dtype))


# ----------------------------------------------------------------------- parsing


def _describe(x) -> str:
    if isinstance(x, bool):
        return f"bool {x}"
    if isinstance(x, (int, float)):
        return f"{type(x).__name__} {x!r}"
    if isinstance(x, str):
        return f"str {x!r}"
    if isinstance(x, Mapping):
        return "a table"
    if isinstance(x, (list, tuple)):
        return f"an array of length {len(x)}"
    return type(x).__name__


class _Ctx:
    def __init__(self, source: str):
        self.source = source

    def fail(self, field: str, problem: str):
        raise ScenarioError(self.source, field, problem)

    def table(self, field, x) -> Mapping:
        if not isinstance(x, Mapping):
            self.fail(field, f"expected a table, got {_describe(x)}")
        return x

    def keys(self, field, x: Mapping, allowed, required=()):
        for k in x:
            if k not in allowed:
                where = f"{field}." if field else ""
                self.fail(
                    f"{where}{k}",
                    f"unknown key (allowed: {', '.join(allowed)})",
                )
        for k in required:
            if k not in x:
                where = f"{field}." if field else ""
                self.fail(f"{where}{k}", "missing required key")

    def number(self, field, x, *, positive=False, limit=None, bounds=None) -> float:
        """A finite number; ``|v| <= limit`` and ``lo <= v <= hi`` where given."""
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            self.fail(field, f"expected a number, got {_describe(x)}")
        try:
            v = float(x)
        except OverflowError:
            v = math.inf
        if not math.isfinite(v):
            shown = (
                repr(x)
                if len(repr(x)) <= 24
                else f"{repr(x)[:12]}... ({len(repr(x))} digits)"
            )
            self.fail(field, f"must be finite, got {shown}")
        if positive and v <= 0:
            self.fail(field, f"must be positive, got {x!r}")
        if limit is not None and abs(v) > limit:
            self.fail(field, f"must lie in [-{limit:g}, {limit:g}], got {x!r}")
        if bounds is not None and not bounds[0] <= v <= bounds[1]:
            self.fail(field, f"must lie in [{bounds[0]:g}, {bounds[1]:g}], got {x!r}")
        return v

    def bound(self, field, key, x) -> float:
        """A per-vehicle bound (``max_curvature``, ...) within :data:`BOUND_RANGES`."""
        return self.number(field, x, positive=True, bounds=BOUND_RANGES[key])

    def vector(self, field, x, n, *, limit=COORDINATE_LIMIT) -> tuple[float, ...]:
        if not isinstance(x, (list, tuple)):
            self.fail(field, f"expected an array of {n} numbers, got {_describe(x)}")
        if len(x) != n:
            self.fail(
                field,
                f"expected {n} numbers for a {n}D scenario, got {len(x)}",
            )
        return tuple(
            self.number(f"{field}[{i}]", e, limit=limit) for i, e in enumerate(x)
        )

    def boolean(self, field, x) -> bool:
        if not isinstance(x, bool):
            self.fail(field, f"expected true or false, got {_describe(x)}")
        return x

    def integer(self, field, x, *, minimum, maximum=None) -> int:
        if isinstance(x, bool) or not isinstance(x, int):
            self.fail(field, f"expected an integer, got {_describe(x)}")
        if x < minimum:
            self.fail(field, f"must be at least {minimum}, got {x}")
        if maximum is not None and x > maximum:
            self.fail(field, f"must be at most {maximum}, got {x}")
        return x

    def string(self, field, x) -> str:
        if not isinstance(x, str):
            self.fail(field, f"expected a string, got {_describe(x)}")
        if not x.strip():
            self.fail(field, "must be a non-empty string")
        return x


def _parse_pose(ctx: _Ctx, field: str, x, n: int) -> Pose:
    x = ctx.table(field, x)
    ctx.keys(field, x, _POSE_KEYS, required=("position",))
    pos = ctx.vector(f"{field}.position", x["position"], n)
    has_h, has_d = "heading_deg" in x, "direction" in x
    if has_h and has_d:
        ctx.fail(f"{field}.direction", "give either heading_deg or direction, not both")
    if not (has_h or has_d):
        ctx.fail(f"{field}.heading_deg", "missing required key (or give direction)")
    if "climb_deg" in x:
        if n == 2:
            ctx.fail(
                f"{field}.climb_deg", "only allowed in 3D scenarios (dimension = 3)"
            )
        if has_d:
            ctx.fail(f"{field}.climb_deg", "not allowed with direction")
    if has_h:
        h = ctx.number(f"{field}.heading_deg", x["heading_deg"])
        c = None
        if "climb_deg" in x:
            c = ctx.number(f"{field}.climb_deg", x["climb_deg"])
            if not -90.0 < c < 90.0:
                ctx.fail(f"{field}.climb_deg", f"must lie in (-90, 90), got {c}")
        return Pose.from_heading(pos, h, c if n == 3 else None)
    d = ctx.vector(f"{field}.direction", x["direction"], n, limit=None)
    if not any(d):
        ctx.fail(f"{field}.direction", "must be a non-zero vector")
    return Pose.from_direction(pos, d)


def _parse_obstacle(ctx: _Ctx, field: str, x, n: int) -> Obstacle:
    x = ctx.table(field, x)
    if "kind" not in x:
        ctx.fail(f"{field}.kind", "missing required key")
    kind = x["kind"]
    ball = _BALL_KINDS[n]
    if kind not in ("circle", "sphere", "box"):
        ctx.fail(f"{field}.kind", f"expected {ball!r} or 'box', got {_describe(kind)}")
    if kind in ("circle", "sphere") and kind != ball:
        ctx.fail(
            f"{field}.kind", f"{kind!r} is not a {n}D obstacle; use {ball!r} in {n}D"
        )
    if kind == "box":
        ctx.keys(field, x, ("kind", "min", "max"), required=("min", "max"))
        lo = ctx.vector(f"{field}.min", x["min"], n)
        hi = ctx.vector(f"{field}.max", x["max"], n)
        bad = [i for i in range(n) if not lo[i] < hi[i]]
        if bad:
            i = bad[0]
            ctx.fail(
                f"{field}.max[{i}]",
                f"must be greater than min[{i}] = {lo[i]!r}, got {hi[i]!r}",
            )
        return Obstacle("box", min=lo, max=hi)
    ctx.keys(field, x, ("kind", "center", "radius"), required=("center", "radius"))
    c = ctx.vector(f"{field}.center", x["center"], n)
    r = ctx.number(
        f"{field}.radius", x["radius"], positive=True, limit=COORDINATE_LIMIT
    )
    return Obstacle(kind, center=c, radius=r)


def _parse(data, source: str) -> Scenario:
    ctx = _Ctx(source)
    data = ctx.table("", data)
    ctx.keys(
        "", data, _TOP_KEYS + SECTION_KEYS, required=("name", "dimension", "vehicles")
    )
    name = ctx.string("name", data["name"])
    n = data["dimension"]
    if isinstance(n, bool) or not isinstance(n, int) or n not in (2, 3):
        ctx.fail("dimension", f"expected 2 or 3, got {_describe(n)}")

    defaults = ctx.table("defaults", data.get("defaults", {}))
    ctx.keys("defaults", defaults, _BOUND_KEYS)
    dvals = {
        k: ctx.bound(f"defaults.{k}", k, defaults[k])
        for k in _BOUND_KEYS
        if k in defaults
    }

    raw_vehicles = data["vehicles"]
    if not isinstance(raw_vehicles, (list, tuple)):
        ctx.fail(
            "vehicles", f"expected an array of tables, got {_describe(raw_vehicles)}"
        )
    if not raw_vehicles:
        ctx.fail("vehicles", "must list at least one vehicle")
    vehicles = []
    seen: dict[str, int] = {}
    for i, rv in enumerate(raw_vehicles):
        f = f"vehicles[{i}]"
        rv = ctx.table(f, rv)
        ctx.keys(f, rv, _VEHICLE_KEYS, required=("name", "start", "goal"))
        vname = ctx.string(f"{f}.name", rv["name"])
        if vname in seen:
            ctx.fail(
                f"{f}.name",
                f"duplicate vehicle name {vname!r} (also vehicles[{seen[vname]}])",
            )
        seen[vname] = i
        start = _parse_pose(ctx, f"{f}.start", rv["start"], n)
        goal = _parse_pose(ctx, f"{f}.goal", rv["goal"], n)
        vals = {}
        for k in _BOUND_KEYS:
            if k in rv:
                vals[k] = ctx.bound(f"{f}.{k}", k, rv[k])
            elif k in dvals:
                vals[k] = dvals[k]
            elif k == "max_torsion" and n == 2:
                vals[k] = math.inf
            else:
                ctx.fail(f"{f}.{k}", "missing (set it in the vehicle or in [defaults])")
        vehicles.append(Vehicle(vname, start, goal, **vals))

    raw_obstacles = data.get("obstacles", [])
    if not isinstance(raw_obstacles, (list, tuple)):
        ctx.fail(
            "obstacles", f"expected an array of tables, got {_describe(raw_obstacles)}"
        )
    obstacles = tuple(
        _parse_obstacle(ctx, f"obstacles[{j}]", ro, n)
        for j, ro in enumerate(raw_obstacles)
    )

    ro = ctx.table("options", data.get("options", {}))
    ctx.keys("options", ro, _OPTION_KEYS)
    opts = {}
    for k in ("equal_length", "enclosing_ball"):
        if k in ro:
            opts[k] = ctx.boolean(f"options.{k}", ro[k])
    if "max_segments" in ro:
        opts["max_segments"] = ctx.integer(
            "options.max_segments", ro["max_segments"], minimum=1
        )
    if "seed" in ro:
        opts["seed"] = ctx.integer(
            "options.seed", ro["seed"], minimum=0, maximum=_MAX_SEED
        )

    sections = {}
    for key in SECTION_KEYS:
        if key not in data:
            continue
        x = data[key]
        if key == "popups":
            if not isinstance(x, (list, tuple)) or not all(
                isinstance(e, Mapping) for e in x
            ):
                ctx.fail(key, f"expected an array of tables, got {_describe(x)}")
        else:
            ctx.table(key, x)
        sections[key] = x
    if "cameras" in sections:
        from ._cameras import parse_cameras

        parse_cameras(sections["cameras"], source=source)  # eager check
    scenario = Scenario(
        name=name,
        dimension=n,
        vehicles=tuple(vehicles),
        obstacles=obstacles,
        options=ScenarioOptions(**opts),
        sections=sections,
    )
    _check_geometry(scenario, source)
    return scenario


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _check_geometry(s: Scenario, source: str):
    """Starts/goals clear of obstacles by Rs and 2 Rs apart; start != goal."""
    ctx = _Ctx(source)
    obstacles = s.obstacles
    if s.options.enclosing_ball:
        obstacles = tuple(ob.enclosing_ball() for ob in obstacles)
    for i, v in enumerate(s.vehicles):
        p0, p1 = np.asarray(v.start.position), np.asarray(v.goal.position)
        if np.linalg.norm(p1 - p0) <= 1e-9 * max(1.0, float(np.linalg.norm(p0))):
            ctx.fail(
                f"vehicles[{i}].goal.position", "coincides with the start position"
            )
        for which, p in (("start", p0), ("goal", p1)):
            for j, ob in enumerate(obstacles):
                dist = ob.distance(p)
                what = (
                    ob.kind
                    if ob is s.obstacles[j]
                    else f"box, as its enclosing {ob.kind}"
                )
                if dist == 0.0:
                    ctx.fail(
                        f"vehicles[{i}].{which}.position",
                        f"{p.tolist()} is inside obstacles[{j}] ({what})",
                    )
                if dist < v.safety_radius:
                    ctx.fail(
                        f"vehicles[{i}].{which}.position",
                        f"{p.tolist()} is {_fmt(dist)} m from obstacles[{j}] ({what}), "
                        f"less than the safety radius {_fmt(v.safety_radius)} m",
                    )
    for which in ("start", "goal"):
        pts = np.asarray([getattr(v, which).position for v in s.vehicles])
        rs = np.asarray([v.safety_radius for v in s.vehicles])
        for i in range(1, len(pts)):
            dist = np.linalg.norm(pts[:i] - pts[i], axis=-1)
            need = rs[:i] + rs[i]
            bad = np.flatnonzero(dist < need)
            if bad.size:
                k = int(bad[0])
                ctx.fail(
                    f"vehicles[{i}].{which}.position",
                    f"{_fmt(dist[k])} m from the {which} of vehicles[{k}] "
                    f"({s.vehicles[k].name!r}), less than Rs_{k} + Rs_{i} = "
                    f"{_fmt(need[k])} m",
                )


# ----------------------------------------------------------------------- loading


def _builtin_dir():
    return resources.files("phjax") / "scenarios"


def list_builtin_scenarios() -> tuple[str, ...]:
    """Names of the scenarios shipped with phjax (e.g. ``"thesis-2d"``)."""
    names = [
        p.name[: -len(".toml")].replace("_", "-")
        for p in _builtin_dir().iterdir()
        if p.name.endswith(".toml")
    ]
    return tuple(sorted(names))


def builtin_scenario(name: str) -> Scenario:
    """A shipped scenario by name (see :func:`list_builtin_scenarios`).

    Raises:
        ScenarioError: for an unknown name.
    """
    names = list_builtin_scenarios()
    key = name.replace("_", "-")
    if key not in names:
        raise ScenarioError(
            name, "", f"unknown built-in scenario (available: {', '.join(names)})"
        )
    res = _builtin_dir() / (key.replace("-", "_") + ".toml")
    return _loads(res.read_text(encoding="utf-8"), "toml", f"builtin:{key}")


def _loads(text: str, fmt: str, source: str) -> Scenario:
    try:
        if fmt == "json":
            data = json.loads(text)
        else:
            data = tomllib.loads(text)
    except json.JSONDecodeError as e:
        raise ScenarioError(source, "", f"invalid JSON: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(source, "", f"invalid TOML: {e}") from None
    return _parse(data, source)


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read and validate a scenario file (``.toml`` or ``.json``) or a built-in name.

    Args:
        path: a file path; ``.json`` files are parsed as JSON, anything else as
            TOML. A string without a file of that name that matches a built-in
            scenario (``"thesis-2d"``) loads the built-in.

    Returns:
        The validated :class:`Scenario`.

    Raises:
        ScenarioError: one line ``"<file>: <field>: <problem>"`` for an unreadable
            or invalid file.

    Examples:
        >>> from phjax.planning._scenario import load_scenario
        >>> s = load_scenario("thesis-2d")
        >>> print(s.dimension, s.vehicle_names)
        2 ('UAV1', 'UAV2', 'UAV3')
    """
    p = Path(path)
    if not p.exists() and isinstance(path, str):
        key = path.replace("_", "-")
        if key.startswith("builtin:"):
            key = key[len("builtin:") :]
        if key in list_builtin_scenarios():
            return builtin_scenario(key)
    source = str(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        problem = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise ScenarioError(source, "", f"cannot read file: {problem}") from None
    return _loads(text, "json" if p.suffix.lower() == ".json" else "toml", source)


# ----------------------------------------------------------------------- TOML out


def _toml_string(x: str) -> str:
    """A TOML basic string: escape quotes, backslashes and control characters."""
    out = []
    for ch in x:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(x) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return repr(x)
    if isinstance(x, str):
        return _toml_string(x)
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(_toml_value(e) for e in x) + "]"
    if isinstance(x, Mapping):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in x.items()) + " }"
    raise TypeError(f"cannot write {type(x).__name__} to TOML")


def _to_toml(d: Mapping) -> str:
    lines = []
    tables, arrays = {}, {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            tables[k] = v
        elif isinstance(v, list) and v and all(isinstance(e, Mapping) for e in v):
            arrays[k] = v
        elif isinstance(v, list) and not v:
            continue  # an empty array of tables is the same as an absent key
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in tables.items():
        lines += ["", f"[{k}]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
    for k, rows in arrays.items():
        for row in rows:
            lines += ["", f"[[{k}]]"] + [
                f"{kk} = {_toml_value(vv)}" for kk, vv in row.items()
            ]
    return "\n".join(lines) + "\n"

"""The ``[mission]`` scenario section (``phjax mission``) and its validation.

::

    [mission]
    altitudes_m = [40.0, 50.0, 60.0]   # constant flight altitude per vehicle [m]
    track_at_s = 12.0                  # the moving target is tasked at this time [s]
    trackers = 2                       # the UAVs nearest the target that track it
    avoid_method = "gradient"          # pop-up replans: curvature | thesis | gradient
    track_method = "gradient"          # chasing rule: thesis | orbit | gradient

A mission scenario is a planar planning scenario (``dimension = 2``: paths at
constant per-vehicle altitudes, obstacles and pop-ups are vertical prisms taller
than the flight altitudes) with the sections of the other verbs: ``[[popups]]``
and ``[cameras]`` (``phjax avoid``), ``[target]`` and ``[tracking]``
(``phjax track``; the target starts moving at ``track_at_s`` from
``target.start``, and ``tracking.duration_s`` is how long the trackers stay).
"""

from __future__ import annotations

import dataclasses

from ..planning._scenario import Scenario, _Ctx

__all__ = ["MissionConfig", "parse_mission"]

_KEYS = ("altitudes_m", "track_at_s", "trackers", "avoid_method", "track_method")
AVOID_METHODS = ("curvature", "thesis", "gradient")
TRACK_METHODS = ("thesis", "orbit", "gradient")


@dataclasses.dataclass(frozen=True)
class MissionConfig:
    """Host-side settings of a mission (parsed and validated).

    Attributes:
        altitudes: ``(n,)`` flight altitude of each vehicle [m].
        track_at_s: when the target is tasked [s] (None: no tracking phase).
        trackers: how many UAVs, the nearest to the target, track it.
        avoid_method, track_method: the methods of the two online stages.
    """

    altitudes: tuple[float, ...]
    track_at_s: float | None = None
    trackers: int = 2
    avoid_method: str = "gradient"
    track_method: str = "gradient"


def parse_mission(scenario: Scenario) -> MissionConfig:
    """Validate a scenario as a mission: ``[mission]`` and the sections it uses.

    Raises:
        ScenarioError: one line ``"<scenario>: <section>.<key>: <problem>"``.
    """
    from ..avoidance._simulate import parse_popups
    from ..planning import parse_cameras
    from ..tracking._config import _parse_target

    src = scenario.name
    ctx = _Ctx(src)
    if scenario.dimension != 2:
        ctx.fail("dimension", "a mission is planar (paths at constant altitudes, "
                 f"mission.altitudes_m), expected 2, got {scenario.dimension}")
    n = scenario.num_vehicles
    data = ctx.table("mission", scenario.sections.get("mission", {}))
    ctx.keys("mission", data, _KEYS)
    if "altitudes_m" in data:
        raw = data["altitudes_m"]
        if not isinstance(raw, (list, tuple)) or len(raw) != n:
            got = f"{len(raw)}" if isinstance(raw, (list, tuple)) else repr(raw)
            ctx.fail("mission.altitudes_m", f"expected one altitude per vehicle "
                     f"({n} numbers), got {got}")
        alts = tuple(ctx.number(f"mission.altitudes_m[{i}]", a, limit=1e5)
                     for i, a in enumerate(raw))
        for i, a in enumerate(alts):
            if a <= 0:
                ctx.fail(f"mission.altitudes_m[{i}]", f"must be positive, got {a!r}")
    else:  # 10 m apart from 40 m up
        alts = tuple(40.0 + 10.0 * i for i in range(n))
    parse_popups(scenario.sections.get("popups"), 2, source=src)
    parse_cameras(scenario.sections.get("cameras"), source=src)
    has_target = "target" in scenario.sections
    track_at = None
    if "track_at_s" in data:
        track_at = ctx.number("mission.track_at_s", data["track_at_s"])
        if track_at < 0:
            ctx.fail("mission.track_at_s", f"must be >= 0, got {track_at!r}")
        if not has_target:
            ctx.fail("target", "missing section: mission.track_at_s needs [target]")
    elif has_target:
        ctx.fail("mission.track_at_s", "missing: [target] is given, say when it is "
                 "tasked")
    if has_target:
        target = _parse_target(ctx, scenario.sections.get("target"))
        slow = [v.name for v in scenario.vehicles if v.speed <= target["speed"]]
        if slow:
            ctx.fail("target.speed", f"{target['speed']!r} m/s must be below every "
                     f"tracker's airspeed ({', '.join(slow)} not faster)")
    trackers = ctx.integer("mission.trackers", data.get("trackers", min(2, n)),
                           minimum=1, maximum=n)
    methods = {}
    for key, allowed in (("avoid_method", AVOID_METHODS),
                         ("track_method", TRACK_METHODS)):
        m = ctx.string(f"mission.{key}", data.get(key, "gradient"))
        if m not in allowed:
            ctx.fail(f"mission.{key}", f"expected one of {', '.join(allowed)}, got "
                     f"{m!r}")
        methods[key] = m
    return MissionConfig(altitudes=tuple(alts), track_at_s=track_at,
                         trackers=trackers, **methods)

"""Settings of the swarm solver (:class:`PlanConfig`)."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

__all__ = ["PlanConfig"]

_DATA = [
    "learning_rate",
    "chain_learning_rate",
    "energy_weight",
    "length_weight",
    "penalty_start",
    "penalty_end",
    "curvature_slack",
    "clearance_slack",
    "separation_slack",
    "length_tolerance",
    "continuity_tolerance",
    "continuity_weight",
    "init_gain",
    "init_spread",
    "chain_threshold",
    "refine_tolerance",
    "refine_curvature_slack",
    "refine_clearance_slack",
    "refine_separation_slack",
    "seed",
]
_META = [
    "num_steps",
    "num_restarts",
    "num_samples",
    "num_time_samples",
    "energy_nodes",
    "max_segments",
    "certify_samples",
    "polish_steps",
    "projection_steps",
    "enclose_boxes",
    "refine_samples",
    "refine_outer_steps",
    "refine_inner_steps",
    "time_limit",
    "baseline_candidate",
    "retry_ratio",
]


@functools.partial(
    jax.tree_util.register_dataclass, data_fields=_DATA, meta_fields=_META
)
@dataclasses.dataclass(frozen=True)
class PlanConfig:
    """Solver settings. Floats are data (a new value never recompiles); the ints
    that shape arrays or loops are static.

    Attributes:
        num_steps: Adam steps per stage (static).
        num_restarts: seeded initialisations per swarm, solved side by side (static).
        num_samples: parameter samples per segment for the sampled costs (static).
        num_time_samples: time samples per segment for the separation cost (static).
        energy_nodes: Gauss–Legendre nodes of the energy cost (static).
        max_segments: most segments per vehicle when a single one fails; 1
            disables intermediate poses (static). ``None``: the scenario's
            ``options.max_segments`` (3 by default).
        certify_samples: samples per segment of the certificate (>= 2000, static).
        polish_steps: Newton steps of the final length equalisation (static).
        projection_steps: Levenberg–Marquardt steps of the final projection onto
            curvature continuity at the joints and equal lengths (static).
        enclose_boxes: treat boxes as their enclosing balls (static).
        learning_rate: Adam step size (in log-gain / chord units).
        chain_learning_rate: Adam step size of the chain stage's restarts that
            start on the Dubins path (planar; near the optimum's topology,
            smaller steps converge to shorter paths); the other restarts use
            ``learning_rate``.
        energy_weight: weight of ``Σ E · chord``.
        length_weight: weight of ``Σ L / chord``.
        penalty_start, penalty_end: penalty weight at the first and last step
            (geometric continuation).
        curvature_slack: relative slack; costs use ``(1 - slack) κmax`` (and τmax).
        clearance_slack: extra distance [m] demanded by the clearance cost.
        separation_slack: extra distance [m] demanded by the separation cost.
        length_tolerance: equal-length tolerance of the certificate [m].
        continuity_tolerance: largest certified curvature jump at a joint of a
            chain, relative to κmax.
        continuity_weight: weight of the curvature-jump penalty (relative to
            the other penalties).
        init_gain: initial end-derivative magnitude (chord units).
        init_spread: spread of the restarts' log-gains.
        chain_threshold: a feasible planar single segment longer than
            ``(1 + chain_threshold)`` times its Dubins length (the lower bound)
            is re-planned as a chain too, and the shorter certified plan kept;
            ``inf`` disables (chains then only replace failing segments).
        refine_samples: samples per segment (and time samples) of the
            constrained solve's constraints (static).
        refine_outer_steps: multiplier updates of the constrained solve after
            the penalty stage; 0 disables it (static).
        refine_inner_steps: L-BFGS iterations per multiplier update (static).
        refine_tolerance: largest sampled violation the constrained solve
            accepts (relative units: curvature over the bound, distances over
            the chord scale).
        refine_curvature_slack, refine_clearance_slack, refine_separation_slack:
            the constrained solve's tightening of the bounds (relative for
            curvature and torsion, metres for distances) so that the exact
            certificate passes between the samples.
        seed: seed of the restarts' random perturbations.
        time_limit: solving-time budget [s] of the escalation ladder (compile
            time not counted): a swarm that fails certification is re-planned
            at the next level (new seed and wider slacks; more restarts,
            steps and refinement samples; one more segment) while the solves
            so far took less; a
            positive budget always buys an uncertified swarm the first level,
            however long level 0 took (in a large batch or on a loaded
            machine its share alone can exceed the budget); ``0`` or
            ``None``: no escalation (host-side, never traced). In a batch
            (:func:`~phjax.planning.plan_swarms`) the budget is per swarm: the
            batch's solving time divided by its number of swarms.
        baseline_candidate: for swarms with equal arrival, also build the
            thesis' construction and keep it where it certifies and is shorter
            than the gradient plan (host-side; ``PlanResult.level`` then names
            it).
        retry_ratio: a certified planar swarm with a vehicle longer than
            ``retry_ratio`` times its Dubins lower bound (with equal arrival:
            the bound on the common flight time, ``V_i max_j D_j / V_j``) is
            also re-planned at the ladder's first level (a new seed and wider
            slacks: data, so batches of up to 8 swarms reuse the compiled
            solver), and the shorter certified plan kept: one
            penalty-stage draw can certify a long detour while a short plan
            was a small step from feasible. ``None``: only uncertified swarms
            escalate (host-side, never traced; needs ``time_limit``).
    """

    num_steps: int = 400
    num_restarts: int = 6
    num_samples: int = 48
    num_time_samples: int = 48
    energy_nodes: int = 24
    max_segments: int | None = None
    certify_samples: int = 2000
    polish_steps: int = 8
    projection_steps: int = 8
    enclose_boxes: bool = False
    learning_rate: float | jax.Array = 0.05
    chain_learning_rate: float | jax.Array = 0.005
    energy_weight: float | jax.Array = 0.005
    length_weight: float | jax.Array = 1.0
    penalty_start: float | jax.Array = 1.0e3
    penalty_end: float | jax.Array = 1.0e6
    curvature_slack: float | jax.Array = 0.03
    clearance_slack: float | jax.Array = 0.1
    separation_slack: float | jax.Array = 0.2
    length_tolerance: float | jax.Array = 1.0e-6
    continuity_tolerance: float | jax.Array = 1.0e-6
    continuity_weight: float | jax.Array = 1.0
    init_gain: float | jax.Array = 1.2
    init_spread: float | jax.Array = 0.35
    chain_threshold: float | jax.Array = 0.03
    refine_samples: int = 96
    refine_outer_steps: int = 12
    refine_inner_steps: int = 40
    refine_tolerance: float | jax.Array = 1.0e-7
    refine_curvature_slack: float | jax.Array = 0.005
    refine_clearance_slack: float | jax.Array = 0.05
    refine_separation_slack: float | jax.Array = 0.08
    seed: int | jax.Array = 0
    time_limit: float | None = 60.0
    baseline_candidate: bool = True
    retry_ratio: float | None = 1.1

    def __post_init__(self):
        if not isinstance(self.num_steps, int) or self.num_steps < 1:
            raise ValueError(f"`num_steps` must be an int >= 1, got {self.num_steps!r}")
        if not isinstance(self.num_restarts, int) or self.num_restarts < 1:
            raise ValueError(
                f"`num_restarts` must be an int >= 1, got {self.num_restarts!r}"
            )
        if self.max_segments is not None and (
            not isinstance(self.max_segments, int) or self.max_segments < 1
        ):
            raise ValueError(
                f"`max_segments` must be None or an int >= 1, got {self.max_segments!r}"
            )
        if not isinstance(self.projection_steps, int) or self.projection_steps < 0:
            raise ValueError(
                f"`projection_steps` must be an int >= 0, got {self.projection_steps!r}"
            )
        if not isinstance(self.certify_samples, int) or self.certify_samples < 2:
            raise ValueError(
                f"`certify_samples` must be an int >= 2, got {self.certify_samples!r}"
            )
        if self.time_limit is not None and not (
            isinstance(self.time_limit, (int, float)) and self.time_limit >= 0
        ):
            raise ValueError(
                f"`time_limit` must be None or a number >= 0, got {self.time_limit!r}"
            )
        if self.retry_ratio is not None and not (
            isinstance(self.retry_ratio, (int, float)) and self.retry_ratio >= 1
        ):
            raise ValueError(
                f"`retry_ratio` must be None or a number >= 1, got {self.retry_ratio!r}"
            )
        for name in ("num_samples", "num_time_samples", "energy_nodes"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 2:
                raise ValueError(f"`{name}` must be an int >= 2, got {v!r}")

    @classmethod
    def preset(cls, name: str, **overrides) -> PlanConfig:
        """A named configuration: ``"default"`` (the defaults), ``"fast"``
        (single segments, 2 restarts, 150 penalty steps, a shorter constrained
        refinement, no escalation and no thesis construction: for throughput
        when the scenarios are easy; check ``feasible``) or ``"smoke"`` (30
        penalty steps, one restart, no refinement, escalation or thesis
        construction: a quick run of a script's plumbing, not for results).

        Raises:
            ValueError: for an unknown name.
        """
        presets = {
            "default": {},
            "fast": dict(
                num_steps=150,
                num_restarts=2,
                max_segments=1,
                refine_outer_steps=6,
                refine_inner_steps=25,
                time_limit=None,
                baseline_candidate=False,
            ),
            "smoke": dict(
                num_steps=30,
                num_restarts=1,
                max_segments=1,
                refine_outer_steps=0,
                time_limit=None,
                baseline_candidate=False,
            ),
        }
        if name not in presets:
            raise ValueError(f"`name` must be one of {sorted(presets)}, got {name!r}")
        return cls(**{**presets[name], **overrides})

    def data(self, dtype) -> PlanConfig:
        """Copy with the data fields as arrays of ``dtype`` (seed as int32)."""
        kw = {}
        for name in _DATA:
            v = getattr(self, name)
            kw[name] = jnp.asarray(v, dtype=jnp.int32 if name == "seed" else dtype)
        return dataclasses.replace(self, **kw)

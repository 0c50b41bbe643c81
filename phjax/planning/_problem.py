"""The array form of a swarm planning problem: what the jitted solver consumes.

A :class:`SwarmProblem` is a registered pytree of fixed-capacity arrays with masks,
so that swarms of different sizes and obstacle counts share one compiled solver
(pad to a capacity, mask the padding). A batch of swarms is the same pytree with
one more leading axis on every leaf.

Axis names: ``agent`` (A, vehicle capacity), ``obstacle`` (O, obstacle capacity),
``dim`` (2 or 3).
"""

from __future__ import annotations

import dataclasses
import functools

import jax

#: ``obstacle_kind`` codes.
OBSTACLE_BALL = (
    0  # circle (2D) or sphere (3D): ``obstacle_center``, ``obstacle_radius``
)
OBSTACLE_BOX = 1  # axis-aligned rectangle/box: ``obstacle_lo``, ``obstacle_hi``


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "start",
        "goal",
        "start_direction",
        "goal_direction",
        "max_curvature",
        "max_torsion",
        "safety_radius",
        "speed",
        "agent_mask",
        "obstacle_kind",
        "obstacle_center",
        "obstacle_radius",
        "obstacle_lo",
        "obstacle_hi",
        "obstacle_mask",
        "equal_length",
    ],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class SwarmProblem:
    """One swarm (or a batch of swarms, with a leading batch axis on every leaf).

    Attributes:
        start: start positions, ``(*batch, A, dim)`` [m].
        goal: goal positions, ``(*batch, A, dim)`` [m].
        start_direction: unit start tangents, ``(*batch, A, dim)``.
        goal_direction: unit goal tangents, ``(*batch, A, dim)``.
        max_curvature: curvature bounds, ``(*batch, A)`` [1/m].
        max_torsion: torsion bounds, ``(*batch, A)`` [1/m] (ignored in 2D).
        safety_radius: safety radii Rs, ``(*batch, A)`` [m]; pairs keep 2 Rs apart
            (for unequal radii, ``Rs_i + Rs_j``).
        speed: airspeeds V, ``(*batch, A)`` [m/s].
        agent_mask: ``(*batch, A)`` bool, False for padding.
        obstacle_kind: ``(*batch, O)`` int32, :data:`OBSTACLE_BALL` or
            :data:`OBSTACLE_BOX`.
        obstacle_center: ball centres, ``(*batch, O, dim)`` (boxes: their centre).
        obstacle_radius: ball radii, ``(*batch, O)`` (boxes: 0).
        obstacle_lo: box min corners, ``(*batch, O, dim)`` (balls: centre - r).
        obstacle_hi: box max corners, ``(*batch, O, dim)`` (balls: centre + r).
        obstacle_mask: ``(*batch, O)`` bool, False for padding.
        equal_length: ``(*batch,)`` bool, demand simultaneous arrival (equal
            lengths for equal speeds; in general equal flight times).
    """

    start: jax.Array
    goal: jax.Array
    start_direction: jax.Array
    goal_direction: jax.Array
    max_curvature: jax.Array
    max_torsion: jax.Array
    safety_radius: jax.Array
    speed: jax.Array
    agent_mask: jax.Array
    obstacle_kind: jax.Array
    obstacle_center: jax.Array
    obstacle_radius: jax.Array
    obstacle_lo: jax.Array
    obstacle_hi: jax.Array
    obstacle_mask: jax.Array
    equal_length: jax.Array

    @property
    def dim(self) -> int:
        return self.start.shape[-1]

    @property
    def num_agents(self) -> int:
        """Agent capacity A (padding included)."""
        return self.start.shape[-2]

    @property
    def num_obstacles(self) -> int:
        """Obstacle capacity O (padding included)."""
        return self.obstacle_kind.shape[-1]

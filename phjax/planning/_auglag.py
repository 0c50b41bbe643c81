"""A generic augmented-Lagrangian minimiser with an L-BFGS inner solve.

Solves ``min f(x)`` subject to ``g(x) <= 0`` and ``h(x) = 0`` for a pytree ``x``
by the Powell–Hestenes–Rockafellar augmented Lagrangian (Nocedal & Wright,
*Numerical Optimization*, 2nd ed., §17.4, eq. 17.65)::

    L(x; λ, ν, μ) = f(x) + Σ_j ν_j h_j + μ/2 Σ_j h_j²
                  + 1/(2μ) Σ_i [max(0, λ_i + μ g_i)² − λ_i²]

Each outer iteration minimises ``L`` over ``x`` by L-BFGS with optax's zoom line
search (:func:`optax.lbfgs`) until the gradient norm is below
``inner_tolerance`` or ``inner_steps`` are spent, then updates the multipliers
``λ ← max(0, λ + μ g)``, ``ν ← ν + μ h`` and, when the violation did not shrink
by ``progress``, grows the penalty ``μ``. It stops when the largest violation
``max(max g⁺, max |h|)`` is at most ``tolerance`` and the multiplier-update
step moved ``x`` little, or after ``outer_steps``.

The function is pure and unbatched: ``jax.vmap`` it over problems (its loops are
``lax.while_loop``; under ``vmap`` a finished problem keeps its state while the
others go on, so each stops at its own tolerance) and ``jax.jit`` the caller.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

__all__ = ["ALConfig", "ALResult", "minimize_constrained"]


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "tolerance",
        "inner_tolerance",
        "penalty_init",
        "penalty_growth",
        "penalty_max",
        "progress",
    ],
    meta_fields=["outer_steps", "inner_steps", "memory_size", "linesearch_steps"],
)
@dataclasses.dataclass(frozen=True)
class ALConfig:
    """Settings of :func:`minimize_constrained` (floats are data: no recompiles).

    Attributes:
        outer_steps: most multiplier updates (static).
        inner_steps: most L-BFGS iterations per outer step (static).
        memory_size: L-BFGS memory (static).
        linesearch_steps: most zoom line-search steps per iteration (static).
        tolerance: largest accepted constraint violation.
        inner_tolerance: gradient-norm tolerance of the inner solve.
        penalty_init: initial penalty ``μ``.
        penalty_growth: factor on ``μ`` when the violation stalls.
        penalty_max: largest ``μ``.
        progress: the violation must fall below ``progress`` times its previous
            value, else ``μ`` grows.
    """

    outer_steps: int = 20
    inner_steps: int = 50
    memory_size: int = 10
    linesearch_steps: int = 20
    tolerance: float | jax.Array = 1e-6
    inner_tolerance: float | jax.Array = 1e-9
    penalty_init: float | jax.Array = 10.0
    penalty_growth: float | jax.Array = 10.0
    penalty_max: float | jax.Array = 1e9
    progress: float | jax.Array = 0.25

    def __post_init__(self):
        for name in ("outer_steps", "inner_steps", "memory_size", "linesearch_steps"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"`{name}` must be an int >= 1, got {v!r}")


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "x",
        "objective",
        "max_violation",
        "multipliers",
        "penalty",
        "iterations",
        "converged",
    ],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class ALResult:
    """Outcome of :func:`minimize_constrained`.

    Attributes:
        x: the minimiser (same pytree as ``x0``).
        objective: ``f(x)``, shape ``()``.
        max_violation: ``max(max g⁺, max |h|)`` at ``x``, shape ``()``.
        multipliers: ``(λ (n_g,), ν (n_h,))``.
        penalty: the final ``μ``.
        iterations: L-BFGS iterations spent in total, int32 ``()``.
        converged: ``max_violation <= tolerance``.
    """

    x: object
    objective: jax.Array
    max_violation: jax.Array
    multipliers: tuple
    penalty: jax.Array
    iterations: jax.Array
    converged: jax.Array


def _violation(g, h, dtype):
    vg = jnp.max(jax.nn.relu(g), initial=0.0) if g.size else jnp.zeros((), dtype)
    vh = jnp.max(jnp.abs(h), initial=0.0) if h.size else jnp.zeros((), dtype)
    return jnp.maximum(vg, vh).astype(dtype)


def minimize_constrained(
    objective: Callable,
    x0,
    *,
    inequality: Callable | None = None,
    equality: Callable | None = None,
    config: ALConfig | None = None,
    multipliers=None,
    has_constraints: bool = False,
) -> ALResult:
    """Minimise ``objective(x)`` subject to ``inequality(x) <= 0``, ``equality(x) = 0``.

    Args:
        objective: ``x -> ()`` scalar, differentiable.
        x0: initial point, a pytree of float arrays (one dtype).
        inequality: ``x -> (n_g,)``; feasible where every entry is ``<= 0``.
        equality: ``x -> (n_h,)``; feasible where every entry is ``0``.
        config: :class:`ALConfig` (``None``: the defaults).
        multipliers: optional warm start ``(λ (n_g,), ν (n_h,))``.
        has_constraints: ``objective`` returns ``(f, g, h)`` in one call
            (shared work; ``inequality`` and ``equality`` must then be None).

    Returns:
        :class:`ALResult`. Non-finite objective or constraint values count as
        infinite violation (``converged`` False), never as a silent NaN result.

    Examples:
        >>> import jax.numpy as jnp
        >>> r = minimize_constrained(lambda x: jnp.sum(x**2), jnp.array([2.0, 1.0]),
        ...                          inequality=lambda x: jnp.array([1.0 - x[0]]))
        >>> print(jnp.round(r.x, 4), bool(r.converged))
        [1. 0.] True
    """
    config = ALConfig() if config is None else config
    flat0, unravel = ravel_pytree(x0)
    dtype = flat0.dtype
    cfg = jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype), config)

    if has_constraints and (inequality is not None or equality is not None):
        raise ValueError(
            "with `has_constraints=True` the objective returns (f, g, h); "
            "`inequality` and `equality` must be None"
        )

    def fgh(z):
        x = unravel(z)
        if has_constraints:
            fv, gv, hv = objective(x)
        else:
            fv = objective(x)
            gv = jnp.zeros((0,), dtype) if inequality is None else inequality(x)
            hv = jnp.zeros((0,), dtype) if equality is None else equality(x)
        return (
            jnp.asarray(fv, dtype).reshape(()),
            jnp.asarray(gv, dtype).reshape(-1),
            jnp.asarray(hv, dtype).reshape(-1),
        )

    _, g_shape, h_shape = jax.eval_shape(fgh, flat0)
    n_g, n_h = g_shape.shape[0], h_shape.shape[0]
    if multipliers is None:
        lam0, nu0 = jnp.zeros((n_g,), dtype), jnp.zeros((n_h,), dtype)
    else:
        lam0, nu0 = (jnp.asarray(m, dtype).reshape(-1) for m in multipliers)

    def lagrangian(z, lam, nu, mu):
        fz, gz, hz = fgh(z)
        val = fz + jnp.sum(nu * hz) + 0.5 * mu * jnp.sum(hz**2)
        val = val + jnp.sum(jax.nn.relu(lam + mu * gz) ** 2 - lam**2) / (2.0 * mu)
        return jnp.where(jnp.isfinite(val), val, jnp.inf)

    opt = optax.lbfgs(
        memory_size=config.memory_size,
        linesearch=optax.scale_by_zoom_linesearch(
            max_linesearch_steps=config.linesearch_steps
        ),
    )

    def inner(z, lam, nu, mu):
        fn = lambda y: lagrangian(y, lam, nu, mu)  # noqa: E731
        vg = optax.value_and_grad_from_state(fn)

        def cond(c):
            _, _, k, gnorm, ok = c
            return (k < config.inner_steps) & (gnorm > cfg.inner_tolerance) & ok

        def body(c):
            y, s, k, _, _ = c
            val, grad = vg(y, state=s)
            grad = jnp.where(jnp.isfinite(grad), grad, 0.0)
            upd, s2 = opt.update(grad, s, y, value=val, grad=grad, value_fn=fn)
            y2 = optax.apply_updates(y, upd)
            ok = jnp.all(jnp.isfinite(y2))
            y2 = jnp.where(ok, y2, y)
            gnorm = optax.tree.norm(grad)
            return y2, s2, k + 1, gnorm, ok

        init = (z, opt.init(z), jnp.zeros((), jnp.int32), jnp.asarray(jnp.inf, dtype),
                jnp.asarray(True))
        z, _, k, _, _ = jax.lax.while_loop(cond, body, init)
        return z, k

    def viol(z):
        fz, gz, hz = fgh(z)
        v = _violation(gz, hz, dtype)
        bad = ~(jnp.all(jnp.isfinite(gz)) & jnp.all(jnp.isfinite(hz)))
        return jnp.where(bad | ~jnp.isfinite(fz), jnp.inf, v), gz, hz

    def outer_cond(c):
        _, _, _, _, v, j, _, done = c
        return (j < config.outer_steps) & ~done

    def outer_body(c):
        z, lam, nu, mu, v_prev, j, iters, _ = c
        z2, k = inner(z, lam, nu, mu)
        v, gz, hz = viol(z2)
        lam2 = jax.nn.relu(lam + mu * gz)
        nu2 = nu + mu * hz
        lam2 = jnp.where(jnp.isfinite(lam2), lam2, lam)
        nu2 = jnp.where(jnp.isfinite(nu2), nu2, nu)
        stalled = v > cfg.progress * v_prev
        mu2 = jnp.where(stalled, jnp.minimum(mu * cfg.penalty_growth, cfg.penalty_max),
                        mu)
        step = jnp.max(jnp.abs(z2 - z), initial=0.0)
        scale = 1.0 + jnp.max(jnp.abs(z2), initial=0.0)
        done = (v <= cfg.tolerance) & (step <= 1e-6 * scale)
        return z2, lam2, nu2, mu2, v, j + 1, iters + k, done

    v0 = viol(flat0)[0]
    init = (flat0, lam0, nu0, cfg.penalty_init, v0, jnp.zeros((), jnp.int32),
            jnp.zeros((), jnp.int32), jnp.asarray(False))
    z, lam, nu, mu, v, _, iters, _ = jax.lax.while_loop(outer_cond, outer_body, init)
    v = viol(z)[0]
    return ALResult(
        x=unravel(z),
        objective=fgh(z)[0],
        max_violation=v,
        multipliers=(lam, nu),
        penalty=mu,
        iterations=iters,
        converged=v <= cfg.tolerance,
    )

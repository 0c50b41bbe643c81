"""A generic augmented-Lagrangian minimiser with an L-BFGS inner solve.

Solves ``min f(x)`` subject to ``g(x) <= 0`` and ``h(x) = 0`` for a pytree ``x``
by the Powell–Hestenes–Rockafellar augmented Lagrangian (Nocedal & Wright,
*Numerical Optimization*, 2nd ed., §17.4, eq. 17.65)::

    L(x; λ, ν, μ) = f(x) + Σ_j ν_j h_j + μ/2 Σ_j h_j²
                  + 1/(2μ) Σ_i [max(0, λ_i + μ g_i)² − λ_i²]

Each outer iteration minimises ``L`` over ``x`` by L-BFGS (two-loop recursion,
Nocedal & Wright Algorithm 7.4) with an Armijo backtracking line search until
the gradient norm is below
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
from jax.flatten_util import ravel_pytree

from .._numerics import tied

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
        "initial_violation",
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
        initial_violation: the same at ``x0``.
        multipliers: ``(λ (n_g,), ν (n_h,))``.
        penalty: the final ``μ``.
        iterations: L-BFGS iterations spent in total, int32 ``()``.
        converged: ``max_violation <= tolerance``.
    """

    x: object
    objective: jax.Array
    max_violation: jax.Array
    initial_violation: jax.Array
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

    m_mem = config.memory_size

    def value_aux(z, lam, nu, mu):
        fz, gz, hz = fgh(z)
        val = fz + jnp.sum(nu * hz) + 0.5 * mu * jnp.sum(hz**2)
        val = val + jnp.sum(jax.nn.relu(lam + mu * gz) ** 2 - lam**2) / (2.0 * mu)
        ok = jnp.isfinite(val)
        return jnp.where(ok, val, jnp.inf), (fz, gz, hz)

    def inner(z, lam, nu, mu):
        """L-BFGS (two-loop recursion) with Armijo backtracking on ``L``; one
        gradient and one line-search value trace in the loop (small graphs)."""
        vg = jax.value_and_grad(value_aux, has_aux=True)
        n = z.shape[0]

        def direction(grad, s_mem, y_mem, rho, count, head):
            # newest first: indices head-1, head-2, ... (circular)
            order = (head - 1 - jnp.arange(m_mem)) % m_mem
            valid = jnp.arange(m_mem) < count

            def first(q, i):
                j = order[i]
                a = jnp.where(valid[i], rho[j] * jnp.dot(s_mem[j], q), 0.0)
                return q - a * y_mem[j], a

            q, alpha = jax.lax.scan(first, grad, jnp.arange(m_mem))
            j0 = order[0]
            yy = jnp.dot(y_mem[j0], y_mem[j0])
            gamma = jnp.where(
                count > 0,
                jnp.dot(s_mem[j0], y_mem[j0]) / jnp.where(yy > 0, yy, 1.0),
                1.0,
            )
            r = gamma * q

            def second(r, i):
                j = order[m_mem - 1 - i]
                b = rho[j] * jnp.dot(y_mem[j], r)
                r = (
                    r
                    + jnp.where(valid[m_mem - 1 - i], alpha[m_mem - 1 - i] - b, 0.0)
                    * (s_mem[j])
                )
                return r, None

            r, _ = jax.lax.scan(second, r, jnp.arange(m_mem))
            return -r

        def cond(c):
            k, gnorm, ok = c[0], c[3], c[4]
            return (k <= config.inner_steps) & (gnorm > cfg.inner_tolerance) & ok

        def body(c):
            # the gradient at the current point is taken here, once per
            # iteration (one gradient trace); the memory pair of the previous
            # step is stored with it
            k, y, _, _, _, y_prev, g_prev, moved, s_mem, y_mem, rho, count, head, _ = c
            (val, aux), grad = vg(y, lam, nu, mu)
            grad = jnp.where(jnp.isfinite(grad), grad, 0.0)
            sv, yv = y - y_prev, grad - g_prev
            sy = jnp.dot(sv, yv)
            keep = moved & (sy > 1e-12 * jnp.sqrt(jnp.dot(sv, sv) * jnp.dot(yv, yv)))
            s_mem = jnp.where(keep, s_mem.at[head].set(sv), s_mem)
            y_mem = jnp.where(keep, y_mem.at[head].set(yv), y_mem)
            rho = jnp.where(keep, rho.at[head].set(1.0 / jnp.where(keep, sy, 1.0)), rho)
            head = jnp.where(keep, (head + 1) % m_mem, head)
            count = jnp.where(keep, jnp.minimum(count + 1, m_mem), count)
            gnorm = jnp.sqrt(jnp.dot(grad, grad))
            d = direction(grad, s_mem, y_mem, rho, count, head)
            slope = jnp.dot(grad, d)
            descent = (slope < 0) & (count > 0)
            d = jnp.where(descent, d, -grad)
            slope = jnp.where(descent, slope, -jnp.dot(grad, grad))
            # first try: the quasi-Newton step, or a steepest-descent step of
            # at most a unit move (the loop halves before each evaluation)
            t0 = jnp.where(
                descent,
                1.0,
                jnp.minimum(1.0, 1.0 / jnp.maximum(jnp.max(jnp.abs(d)), 1e-30)),
            )

            def ls_cond(lc):
                j, t, v = lc
                return (j < config.linesearch_steps) & ~(v <= val + 1e-4 * t * slope)

            def ls_body(lc):
                j, t, _ = lc
                t = jnp.where(j == 0, t, 0.5 * t)
                return j + 1, t, value_aux(y + t * d, lam, nu, mu)[0]

            inf = jnp.asarray(jnp.inf, dtype)
            _, t, v_new = jax.lax.while_loop(
                ls_cond, ls_body, tied((0, t0, inf), val)
            )
            accept = (v_new <= val + 1e-4 * t * slope) & (k < config.inner_steps)
            y2 = jnp.where(accept, y + t * d, y)
            # no acceptable step even along the steepest descent: stationary
            ok = accept | descent
            count = jnp.where(accept, count, 0)
            return (
                k + 1,
                y2,
                val,
                jnp.where(ok, gnorm, 0.0),
                ok,
                y,
                grad,
                accept,
                s_mem,
                y_mem,
                rho,
                count,
                head,
                aux,
            )

        zeros = jnp.zeros((m_mem, n), dtype)
        zn = jnp.zeros((n,), dtype)
        init = (
            jnp.zeros((), jnp.int32),
            z,
            jnp.asarray(jnp.inf, dtype),
            jnp.asarray(jnp.inf, dtype),
            jnp.asarray(True),
            zn,
            zn,
            jnp.asarray(False),
            zeros,
            zeros,
            jnp.zeros((m_mem,), dtype),
            jnp.zeros((), jnp.int32),
            jnp.zeros((), jnp.int32),
            aux0,
        )
        out = jax.lax.while_loop(cond, body, tied(init, z[0]))
        # the last point whose value and gradient were evaluated, and its
        # (f, g, h): no extra evaluation
        return out[5], out[0], out[-1]

    def viol(aux):
        fz, gz, hz = aux
        v = _violation(gz, hz, dtype)
        bad = ~(jnp.all(jnp.isfinite(gz)) & jnp.all(jnp.isfinite(hz)))
        return jnp.where(bad | ~jnp.isfinite(fz), jnp.inf, v)

    def outer_cond(c):
        _, _, _, _, v, j, _, done, _ = c
        return (j < config.outer_steps) & ~done

    def outer_body(c):
        z, lam, nu, mu, v_prev, j, iters, _, _ = c
        z2, k, aux = inner(z, lam, nu, mu)
        v = viol(aux)
        _, gz, hz = aux
        lam2 = jax.nn.relu(lam + mu * gz)
        nu2 = nu + mu * hz
        lam2 = jnp.where(jnp.isfinite(lam2), lam2, lam)
        nu2 = jnp.where(jnp.isfinite(nu2), nu2, nu)
        stalled = v > cfg.progress * v_prev
        mu2 = jnp.where(
            stalled, jnp.minimum(mu * cfg.penalty_growth, cfg.penalty_max), mu
        )
        step = jnp.max(jnp.abs(z2 - z), initial=0.0)
        scale = 1.0 + jnp.max(jnp.abs(z2), initial=0.0)
        done = (v <= cfg.tolerance) & (step <= 1e-6 * scale)
        return z2, lam2, nu2, mu2, v, j + 1, iters + k, done, aux[0]

    aux0 = fgh(flat0)
    v0 = viol(aux0)
    init = (
        flat0,
        lam0,
        nu0,
        cfg.penalty_init,
        v0,
        jnp.zeros((), jnp.int32),
        jnp.zeros((), jnp.int32),
        jnp.asarray(False),
        aux0[0],
    )
    z, lam, nu, mu, v, _, iters, _, fz = jax.lax.while_loop(
        outer_cond, outer_body, tied(init, flat0[0])
    )
    return ALResult(
        x=unravel(z),
        objective=fz,
        max_violation=v,
        initial_violation=v0,
        multipliers=(lam, nu),
        penalty=mu,
        iterations=iters,
        converged=v <= cfg.tolerance,
    )

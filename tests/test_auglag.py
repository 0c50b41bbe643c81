"""The augmented-Lagrangian minimiser against problems with closed-form optima."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from phjax.planning._auglag import ALConfig, minimize_constrained


def _disc(x):  # min |x - (2, 1)|² s.t. |x|² <= 1: x* = (2, 1)/√5, λ* = √5 - 1
    return (x[0] - 2.0) ** 2 + (x[1] - 1.0) ** 2


def _disc_g(x):
    return jnp.stack([x[0] ** 2 + x[1] ** 2 - 1.0, -x[0] - 10.0])  # 2nd inactive


def _circle_h(x):  # min x + y s.t. x² + y² = 2: x* = (-1, -1), ν* = 1/2
    return jnp.stack([x[0] ** 2 + x[1] ** 2 - 2.0])


#: the file's tests share `_solve_disc`'s compile: one xdist worker
pytestmark = pytest.mark.xdist_group("auglag")

_X0 = jnp.asarray([[0.0, 0.0], [3.0, -2.0], [-0.5, 4.0]])
_solve_disc = jax.jit(
    jax.vmap(lambda x0: minimize_constrained(_disc, x0, inequality=_disc_g))
)


def test_active_inequality_and_multipliers():
    r = _solve_disc(_X0)
    want = np.array([2.0, 1.0]) / np.sqrt(5.0)
    np.testing.assert_allclose(r.x, np.broadcast_to(want, (3, 2)), atol=1e-7)
    np.testing.assert_allclose(r.multipliers[0][:, 0], np.sqrt(5.0) - 1.0, rtol=1e-6)
    np.testing.assert_array_equal(r.multipliers[0][:, 1], 0.0)  # inactive: λ = 0
    assert bool(np.all(r.converged)) and float(np.max(r.max_violation)) <= 1e-6


def test_vmap_equals_one_by_one():
    batch = _solve_disc(_X0)  # the shape of the test above: no new compile
    one = jax.jit(lambda z: minimize_constrained(_disc, z, inequality=_disc_g))
    for i in range(3):
        ri = one(_X0[i])
        np.testing.assert_allclose(batch.x[i], ri.x, rtol=1e-9, atol=1e-12)


def test_equality_pytree_and_float32():
    def f(p):
        return p["a"] + p["b"][0]

    def h(p):
        return _circle_h(jnp.stack([p["a"], p["b"][0]]))

    for dtype, tol in ((jnp.float64, 1e-7), (jnp.float32, 1e-3)):
        x0 = {"a": jnp.asarray(0.5, dtype), "b": jnp.asarray([-0.2], dtype)}
        cfg = ALConfig(tolerance=1e-6 if dtype == jnp.float64 else 1e-4)
        r = jax.jit(lambda z, c=cfg: minimize_constrained(f, z, equality=h, config=c))(
            x0
        )
        assert r.x["a"].dtype == dtype
        np.testing.assert_allclose([r.x["a"], r.x["b"][0]], [-1.0, -1.0], atol=tol)
        np.testing.assert_allclose(r.multipliers[1], [0.5], rtol=10 * tol)
        assert bool(r.converged)


def test_infeasible_reports_its_violation():
    # x >= 1 and x <= -1 cannot both hold: the least violation is 1 at x = 0
    r = jax.jit(
        lambda z: minimize_constrained(
            lambda x: x[0] ** 2,
            z,
            inequality=lambda x: jnp.stack([1.0 - x[0], x[0] + 1.0]),
            config=ALConfig(outer_steps=8),
        )
    )(jnp.asarray([3.0]))
    assert not bool(r.converged)
    assert float(r.max_violation) == pytest.approx(1.0, abs=1e-3)
    assert np.all(np.isfinite(np.asarray(r.x)))


def test_config_checks():
    with pytest.raises(ValueError, match="`inner_steps` must be an int >= 1, got 0"):
        ALConfig(inner_steps=0)


def test_tied_keeps_every_bit_and_batches_every_loop_carry():
    """`tied` (the loops' initial carries) changes no value, not even a zero's
    sign or a NaN, and under `vmap` makes every carry of a loop batched, the
    counter included (untied, the counter stays unbatched: the loop's batching
    rule then re-batches its body to find that out)."""
    from phjax._numerics import tied

    carry = (jnp.int32(3), jnp.asarray(-0.0), jnp.asarray([jnp.inf, jnp.nan]),
             jnp.asarray(True), jnp.asarray([7, 9], jnp.uint32))
    out = tied(carry, jnp.asarray(0.5))
    for a, b in zip(carry, out, strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes()

    def loop(r, tie):
        init = (jnp.int32(0), r)
        init = tied(init, r) if tie else init
        return jax.lax.while_loop(lambda c: c[0] < 3,
                                  lambda c: (c[0] + 1, c[1] * 2.0), init)

    def counter_shape(tie):
        jaxpr = jax.make_jaxpr(jax.vmap(lambda r: loop(r, tie)))(jnp.ones(4))
        (eqn,) = [e for e in jaxpr.eqns if e.primitive.name == "while"]
        return eqn.outvars[0].aval.shape

    assert counter_shape(True) == (4,)
    assert counter_shape(False) == ()

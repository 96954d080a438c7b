"""The rigorous layer: the jaxpr interpreter encloses the true values (mpmath at 40 digits), refuses what it
does not cover, and the PSD test proves what it claims."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest

import pbctune  # noqa: F401  (float64)
from pbctune._rigorous import (
    ArbBackend,
    IntervalBackend,
    MpmathIVBackend,
    SoundIntervalBackend,
    UnsupportedPrimitiveError,
    arb_bounds,
    decimal_enclosure,
    eig_lower_arb,
    evaluate,
    make_closed_jaxpr,
    to_arb,
)

mp = mpmath.mp
mp.dps = 40
D = mp.mpf


@jax.custom_jvp
def _softplus(x):
    return jnp.log(1.0 + jnp.exp(x))


_softplus.defjvp(lambda p, t: (_softplus(p[0]), t[0] / (1.0 + jnp.exp(-p[0]))))


def _chol2(a, b, c):
    l11 = jnp.sqrt(a)
    l21 = b / l11
    return l11, l21, jnp.sqrt(c - l21 * l21)


_M0 = [["2.0", "0.1", "0.3"], ["0.1", "1.5", "-0.2"], ["0.3", "-0.2", "1.8"]]


def _lax_linalg(x):
    """``cholesky`` and ``triangular_solve`` primitives (the n > 4 models' M^-1 and Md^-1 use them)."""
    import jax.scipy.linalg as jsl

    A = jnp.array([[float(v) for v in r] for r in _M0]) + 0.5 * jnp.outer(x, x)
    L = jnp.linalg.cholesky(A)
    y = jsl.solve_triangular(L, x, lower=True)
    z = jsl.solve_triangular(L, x, lower=True, trans=1)
    w = jax.lax.linalg.triangular_solve(L, x[None], left_side=False, lower=True, transpose_a=True)
    return jnp.sum(L * jnp.arange(1.0, 10.0).reshape(3, 3)) + y @ jnp.array([1.0, 2.0, 3.0]) + 2 * z.sum() + w.sum()


def _mp_lax_linalg(x):
    A = mp.matrix([[D(v) for v in r] for r in _M0]) + D("0.5") * mp.matrix(x) * mp.matrix(x).T
    L = mp.cholesky(A)
    y = mp.lu_solve(L, mp.matrix(x))
    z = mp.lu_solve(L.T, mp.matrix(x))
    w = mp.lu_solve(L, mp.matrix(x))  # x L^T = b: L w^T = b^T
    return sum(L[i, j] * (3 * i + j + 1) for i in range(3) for j in range(3)) + sum(
        (i + 1) * y[i] + 2 * z[i] + w[i] for i in range(3)
    )


# (jax function of x (3,), mpmath function of a list of 3 mpf, box centre, half-width) -- decimals in mpmath
CASES = {
    "lax_linalg": (_lax_linalg, _mp_lax_linalg),
    "arith": (
        lambda x: (x[0] + 0.16) * x[1] - x[2] / (2.5 + x[0]) - (-x[1]),
        lambda x: (x[0] + D("0.16")) * x[1] - x[2] / (D("2.5") + x[0]) + x[1],
    ),
    "powers": (
        lambda x: x[0] ** 2 + x[1] ** 3 - x[2] ** 4 + x[0] ** -2 + jnp.power(x[1], 2.0),
        lambda x: x[0] ** 2 + x[1] ** 3 - x[2] ** 4 + x[0] ** -2 + x[1] ** 2,
    ),
    "sqrt": (
        lambda x: jnp.sqrt(1.0 + x[0] ** 2) + jax.lax.rsqrt(2.0 + x[1]) + jnp.abs(x[2]),
        lambda x: mp.sqrt(1 + x[0] ** 2) + 1 / mp.sqrt(2 + x[1]) + abs(x[2]),
    ),
    "trig": (
        lambda x: jnp.sin(9.81 * x[0]) * jnp.cos(x[1]) + jnp.sin(x[2] + 3.0),
        lambda x: mp.sin(D("9.81") * x[0]) * mp.cos(x[1]) + mp.sin(x[2] + 3),
    ),
    "explog": (
        lambda x: jnp.exp(x[0]) * jnp.log(2.0 + x[1]) + jnp.tanh(x[2]) + jnp.arcsinh(3.0 * x[0] - x[1]),
        lambda x: mp.exp(x[0]) * mp.log(2 + x[1]) + mp.tanh(x[2]) + mp.asinh(3 * x[0] - x[1]),
    ),
    "linalg": (
        lambda x: jnp.sum((jnp.outer(x, x) + jnp.eye(3) * 0.3) @ jnp.array([0.1, -0.2, 0.7])) + jnp.dot(x, x[::-1]),
        lambda x: (
            sum(
                sum((x[i] * x[j] + (D("0.3") if i == j else 0)) * [D("0.1"), D("-0.2"), D("0.7")][j] for j in range(3))
                for i in range(3)
            )
            + sum(x[i] * x[2 - i] for i in range(3))
        ),
    ),
    "structure": (
        lambda x: (
            jnp.concatenate([x[:2].reshape(2, 1), x[1:].reshape(2, 1)], axis=1).T.sum(axis=0).max()
            + jnp.squeeze(jnp.expand_dims(x, 0)[:, 1:2])
            + jnp.pad(x, (1, 2)).sum()
            + jnp.split(x, [1])[1].min()
            + jax.lax.dynamic_slice(x, (1,), (2,))[0]
        ),
        lambda x: max(x[0] + x[1], x[1] + x[2]) + x[1] + sum(x) + min(x[1], x[2]) + x[1],
    ),
    "select": (
        lambda x: (
            jnp.where(x[0] > 0.5, x[1], -x[1]) + jnp.maximum(x[1], x[2]) + jnp.minimum(x[0], 0.2) + jnp.sign(x[2] + 3.0)
        ),
        lambda x: (x[1] if x[0] > D("0.5") else -x[1]) + max(x[1], x[2]) + min(x[0], D("0.2")) + 1,
    ),
    # jnp.diagonal and jnp.trace are lax.platform_dependent (platform_index and cond, a gather on the CPU);
    # lax.switch on an exact index is a cond
    "diagonal": (
        lambda x: (
            jnp.diagonal(jnp.outer(x, x) + jnp.diag(x)) @ jnp.array([1.0, 2.0, 3.0])
            + jnp.trace(jnp.outer(x, jnp.sin(x)))
            + jax.lax.switch(1, [lambda y: y[0], lambda y: 2.0 * y[1], lambda y: y[2]], x)
        ),
        lambda x: sum((x[i] ** 2 + x[i]) * (i + 1) + x[i] * mp.sin(x[i]) for i in range(3)) + 2 * x[1],
    ),
    "calls": (
        lambda x: jax.jit(lambda y: y * 2.0)(x[0]) + _softplus(x[1]) + jax.grad(_softplus)(x[2]) + jnp.arange(3.0) @ x,
        lambda x: 2 * x[0] + mp.log(1 + mp.exp(x[1])) + 1 / (1 + mp.exp(-x[2])) + x[1] + 2 * x[2],
    ),
    "cholesky": (
        lambda x: sum(_chol2(2.0 + x[0] ** 2, 0.3 * x[1], 1.5 + x[2] ** 2)),
        lambda x: (
            lambda l11: l11 + D("0.3") * x[1] / l11 + mp.sqrt(D("1.5") + x[2] ** 2 - (D("0.3") * x[1] / l11) ** 2)
        )(mp.sqrt(2 + x[0] ** 2)),
    ),
}


def test_diagonal_and_trace_are_enclosed_tightly():
    """The covered branch of ``jnp.diagonal`` is a mask and a sum: exact on exact inputs, tight on a box."""
    fj, _ = CASES["diagonal"]
    cj = make_closed_jaxpr(fj, jnp.full(3, 0.3))
    assert "platform_index" in str(cj.jaxpr)
    x = np.array([0.2, -0.4, 0.7])
    corners = np.array(np.meshgrid(*[[-1e-3, 1e-3]] * 3)).reshape(3, -1).T + x
    span = np.ptp([float(fj(jnp.asarray(c))) for c in corners])  # the function is monotone on this box
    for B in (IntervalBackend, ArbBackend):
        bk = B(2)
        lo, hi = np.vstack([x - 1e-3, x]), np.vstack([x + 1e-3, x])
        (out,) = evaluate(cj, bk, [bk.from_bounds(lo, hi)])
        blo, bhi = arb_bounds(out) if B is ArbBackend else bk.bounds(out)
        assert span <= bhi[0] - blo[0] < 1.5 * span, (B, blo, bhi, span)
        assert bhi[1] - blo[1] < 1e-13  # a point: only rounding


@pytest.mark.parametrize("name", sorted(CASES))
def test_interval_encloses_true_values(name):
    """Every enclosure (numpy intervals, sound numpy intervals, arb, mpmath iv) contains the 40-digit value at
    64 points per box."""
    fj, fm = CASES[name]
    cj = make_closed_jaxpr(fj, jnp.full(3, 0.3))
    rng = np.random.default_rng(7)
    centres = rng.uniform(0.1, 1.0, size=(6, 3)) * rng.choice([-1, 1], size=(6, 3))
    centres[:, 0] = np.abs(centres[:, 0]) + 0.05  # keep x0 away from 0 (x0^-2)
    rad = rng.uniform(1e-3, 0.05, size=(6, 3))
    lo, hi = centres - rad, centres + rad
    bounds = []
    for B in (IntervalBackend, SoundIntervalBackend, ArbBackend, MpmathIVBackend):
        bk = B(len(lo))
        (out,) = evaluate(cj, bk, [bk.from_bounds(lo, hi)])
        assert not bk.invalid.any()
        bounds.append(arb_bounds(out) if B is ArbBackend else bk.bounds(out))
    for k in range(len(lo)):
        pts = lo[k] + (hi[k] - lo[k]) * rng.uniform(size=(64, 3))
        pts[:2] = [lo[k], hi[k]]
        for x in pts:
            v = fm([D(float(t)) for t in x])
            for blo, bhi in bounds:
                assert D(float(blo[k])) <= v <= D(float(bhi[k])), (name, x, v, blo[k], bhi[k])


def test_decimal_constants_enclosed_as_decimals():
    lo, hi = decimal_enclosure(np.array([0.16, 9.81, 0.5, 3.0]))
    for f, a, b in zip(["0.16", "9.81", "0.5", "3"], lo, hi):
        assert D(float(a)) <= D(f) <= D(float(b))
    assert lo[2] == hi[2] == 0.5 and lo[3] == hi[3] == 3.0
    assert hi[0] == np.nextafter(lo[0], np.inf)


def test_outward_rounding_one_third():
    bk = IntervalBackend(1)
    one, three = bk.exact(np.array(1.0)), bk.exact(np.array(3.0))
    q = bk.div(one, three)
    assert q.lo[0] < D(1) / 3 < q.hi[0]
    s = bk.reduce_sum(bk.exact(np.full(1000, 0.1)), (1,))  # 1000 x fl(0.1)
    assert s.lo[0] <= D(float(0.1)) * 1000 <= s.hi[0]


def test_division_by_zero_and_sqrt_domain_flag_the_box():
    cj = make_closed_jaxpr(lambda x: 1.0 / x[0] + jnp.sqrt(x[1]), jnp.ones(2))
    bk = IntervalBackend(3)
    lo = np.array([[-0.1, 1.0], [1.0, -0.1], [1.0, 1.0]])
    (out,) = evaluate(cj, bk, [bk.from_bounds(lo, lo + 0.2)])
    assert bk.invalid.tolist() == [True, True, False]


@pytest.mark.parametrize(
    "fn,prim",
    [
        (lambda x: jnp.arctan2(x[0], x[1]), "atan2"),
        (lambda x: jnp.sort(x)[0], "sort"),
        (lambda x: jax.lax.erf(x[0]), "erf"),
    ],
)
def test_uncovered_primitive_is_refused_by_name(fn, prim):
    cj = make_closed_jaxpr(fn, jnp.ones(2))
    bk = IntervalBackend(1)
    with pytest.raises(UnsupportedPrimitiveError, match=f"'{prim}'"):
        evaluate(cj, bk, [bk.from_bounds(np.zeros((1, 2)), np.ones((1, 2)))])


def test_cond_runs_the_branch_each_box_decides_and_refuses_an_undecided_one():
    """``lax.cond`` on a comparison: each box gets its own branch; a box that straddles the switch is refused."""
    fn = lambda x: jax.lax.cond(x[0] > 0.0, lambda y: y[1] * 3.0, lambda y: -y[1], x)  # noqa: E731
    cj = make_closed_jaxpr(fn, jnp.ones(2))
    assert "cond" in {e.primitive.name for e in cj.jaxpr.eqns}
    lo = np.array([[0.1, 1.0], [-0.5, 1.0]])
    for B in (IntervalBackend, ArbBackend):
        bk = B(2)
        (out,) = evaluate(cj, bk, [bk.from_bounds(lo, lo + 0.2)])
        blo, bhi = arb_bounds(out) if B is ArbBackend else bk.bounds(out)
        assert blo[0] <= 3.0 and bhi[0] >= 3.6 and bhi[0] < 3.7  # 3 y1 on [1, 1.2]
        assert blo[1] <= -1.2 and bhi[1] >= -1.0 and blo[1] > -1.3  # -y1
    bk = IntervalBackend(1)
    with pytest.raises(UnsupportedPrimitiveError, match="undecided comparison"):
        evaluate(cj, bk, [bk.from_bounds(np.array([[-0.1, 1.0]]), np.array([[0.1, 1.2]]))])


def test_switch_box_by_box_with_a_constant_branch_and_domain_flags_of_the_branch_taken_only():
    """``lax.switch`` on an index each box decides: a constant branch beside box-dependent ones, and a branch's
    domain error (sqrt of a negative) flags only the boxes that take that branch."""
    branches = [lambda y: jnp.float64(5.0), lambda y: jnp.sqrt(y[1]), lambda y: y[0] * y[1]]
    fn = lambda x: jax.lax.switch((x[0] > 0.0).astype(int) + (x[0] > 1.0).astype(int), branches, x)  # noqa: E731
    cj = make_closed_jaxpr(fn, jnp.ones(2))
    lo = np.array([[-1.0, -4.0], [0.5, 4.0], [2.0, -3.0], [0.5, -1.0]])
    hi = lo + 0.1
    for B in (IntervalBackend, ArbBackend):
        bk = B(4)
        (out,) = evaluate(cj, bk, [bk.from_bounds(lo, hi)])
        blo, bhi = arb_bounds(out) if B is ArbBackend else bk.bounds(out)
        assert blo[0] <= 5.0 <= bhi[0] and bhi[0] - blo[0] < 1e-12  # branch 0 (a constant)
        assert blo[1] <= 2.0 and np.sqrt(4.1) <= bhi[1] < 2.03  # branch 1: sqrt(y1) on [4, 4.1]
        assert blo[2] <= 2.1 * -3.0 and bhi[2] >= 2.0 * -2.9 and blo[2] > -6.4  # branch 2: y0 y1
        # boxes 0 and 2 take no sqrt branch although y1 < 0 there; box 3 takes it on y1 < 0
        assert bk.invalid.tolist() == [False, False, False, True], B


def test_psd_arb_proves_exactly_what_holds():
    rng = np.random.default_rng(3)
    for _ in range(10):
        Q, _ = np.linalg.qr(rng.normal(size=(4, 4)))
        w = rng.uniform(0.5, 2.0, size=4)
        A = Q @ np.diag(w) @ Q.T
        A = 0.5 * (A + A.T)
        rad = 1e-3
        balls = to_arb(A - rad, A + rad)
        lam = np.linalg.eigvalsh(A)[0]
        assert eig_lower_arb(balls, lam - 4 * 4 * rad - 1e-9)  # ||R||_2 <= 4 rad for a 4x4 radius matrix
        assert not eig_lower_arb(balls, lam + 1e-6)  # no matrix of the set has lambda_min above the midpoint's


def _ill_conditioned_set(rng, d=3):
    """A symmetric interval matrix ``[C - R, C + R]``: ``C`` with eigenvalues spread over ~4 decades, ``R``
    relative to ``|C|`` entrywise (as interval evaluations give)."""
    Q, _ = np.linalg.qr(rng.normal(size=(d, d)))
    lam = np.geomspace(1e-3, 2.0, d) * np.exp(rng.normal(size=d))
    C = Q @ np.diag(lam) @ Q.T
    C = 0.5 * (C + C.T)
    R = np.abs(rng.normal(size=(d, d)))
    R = 10 ** rng.uniform(-4, -1) * np.abs(C) * 0.5 * (R + R.T)
    return C, R


def test_whitened_psd_test_proves_what_jacobi_cannot_and_nothing_false():
    """`psd_scaled` (screen) and `psd_scaled_arb` (proof) whiten by the midpoint's inverse root where the Jacobi
    radius test fails. Every set either proves is positive definite at its vertices and random members; a set
    holding an indefinite matrix is never proven; and the whitening proves sets the Jacobi test alone cannot."""
    from pbctune._rigorous._psd import (
        _pow2_scale,
        _preconditioned_lower,
        eig_lower_interval,
        psd_scaled,
        psd_scaled_arb,
    )

    rng = np.random.default_rng(0)
    gained = 0
    for _ in range(300):
        C, R = _ill_conditioned_set(rng)
        lo, hi = C - R, C + R
        sc = _pow2_scale(np.diag(C))
        D = np.outer(sc, sc)
        jacobi = bool(eig_lower_interval((lo * D)[None], (hi * D)[None])[0] >= 0)  # the Jacobi-scaled test alone
        screen = bool(psd_scaled(lo[None], hi[None])[0])
        proof = psd_scaled_arb(to_arb(lo, hi))
        if proof:
            members = [C + s * R for s in (np.ones_like(R), -np.ones_like(R))]
            members += [
                C + np.triu(E, 1) + np.triu(E, 1).T + np.diag(np.diag(E)) for E in rng.uniform(-1, 1, (50, 3, 3)) * R
            ]
            assert min(np.linalg.eigvalsh(M)[0] for M in members) > 0
        gained += (
            proof and not jacobi and screen and bool(_preconditioned_lower((lo * D)[None], (hi * D)[None])[0] >= 0)
        )
        # the same set shifted so that its midpoint is indefinite: never proven, by either test
        shift = np.linalg.eigvalsh(C)[0] + 1e-4
        assert not psd_scaled_arb(to_arb(lo - shift * np.eye(3), hi - shift * np.eye(3)))
        assert not psd_scaled((lo - shift * np.eye(3))[None], (hi - shift * np.eye(3))[None])[0]
    assert gained >= 10, gained  # the whitening proves sets the Jacobi radius test fails on


def test_arb_even_powers_and_abs_of_balls_about_zero_are_hulls():
    """Ball arithmetic's ``x * x`` of ``[m +- r]`` with ``r > |m|`` reaches below 0; the backend's square, even
    powers and ``abs`` are the hull of the values at the ends instead, and still enclose every sampled value."""
    from flint import arb

    from pbctune._rigorous._arb import ArbBackend

    rng = np.random.default_rng(8)
    mids, rads = rng.uniform(-1, 1, 200), rng.uniform(0, 1.5, 200)
    bk = ArbBackend(200)
    a = np.array([arb(float(m), float(r)) for m, r in zip(mids, rads)], dtype=object)
    for name, out, f, even in (
        ("square", bk.sqr(a), np.square, True),
        ("pow3", bk.integer_pow(a, 3), lambda x: x**3, False),
        ("pow4", bk.integer_pow(a, 4), lambda x: x**4, True),
        ("abs", bk.abs(a), np.abs, True),
    ):
        lo, hi = (np.array([float(getattr(x, e)().mid()) for x in out]) for e in ("lower", "upper"))
        x = mids[:, None] + rads[:, None] * np.linspace(-1, 1, 41)[None]
        v = f(x)
        assert np.all(lo[:, None] <= v + 1e-12) and np.all(v <= hi[:, None] + 1e-12), name
        if even:  # the plain ball product's lower end is -(2 |m| r + r^2) + m^2 < 0 for r > |m| (sqrt 2 - 1)
            assert np.all(lo >= -1e-8 * hi), (name, lo.min())  # arb stores radii to 30 bits
    naive = np.array([float((x * x).lower().mid()) for x in a])
    assert naive.min() < -0.1  # the ball product alone would not do


@pytest.mark.parametrize(
    "a, b, want",
    [
        # 0 * inf endpoint products: the real product of the intervals, never NaN
        ((0.0, 0.0), (-np.inf, np.inf), (0.0, 0.0)),
        ((0.0, 2.0), (-np.inf, 3.0), (-np.inf, 6.0)),
        ((-1.0, 0.0), (5.0, np.inf), (-np.inf, 0.0)),
        ((0.0, np.inf), (0.0, np.inf), (0.0, np.inf)),
        ((0.0, 0.0), (1.0, np.inf), (0.0, 0.0)),
        ((-np.inf, 0.0), (0.0, 0.0), (0.0, 0.0)),
        ((-2.0, 3.0), (-np.inf, np.inf), (-np.inf, np.inf)),
        # finite: the hull of the four endpoint products, rounded outward
        ((-2.0, 3.0), (-5.0, 7.0), (-15.0, 21.0)),
        ((0.1, 0.3), (0.7, 0.9), (0.07, 0.27)),
    ],
)
def test_interval_product_of_endpoints_with_zero_and_infinity(a, b, want):
    bk = IntervalBackend(1)
    r = bk.mul(bk.from_bounds(np.array([a[0]]), np.array([a[1]])), bk.from_bounds(np.array([b[0]]), np.array([b[1]])))
    lo, hi = float(r.lo[0]), float(r.hi[0])
    assert not (np.isnan(lo) or np.isnan(hi))
    assert lo <= want[0] and hi >= want[1]
    # at most one ulp outward (exact 0 and infinite ends stay where they are, up to the rounding step)
    assert lo >= np.nextafter(np.nextafter(want[0], -np.inf), -np.inf) and hi <= np.nextafter(
        np.nextafter(want[1], np.inf), np.inf
    )


_ELEMENTARY = {
    "sin": (np.sin, mp.sin),
    "cos": (np.cos, mp.cos),
    "exp": (np.exp, mp.exp),
    "log": (np.log, mp.log),
    "tanh": (np.tanh, mp.tanh),
    "asinh": (np.arcsinh, mp.asinh),
}


@pytest.mark.parametrize("name", sorted(_ELEMENTARY))
def test_sound_backend_proves_elementary_functions_at_hard_points(name):
    """`SoundIntervalBackend` takes each elementary function at an interval's ends from arb: the 40-digit value
    lies inside at arguments where libm's error and the argument reduction are hardest (near multiples of
    pi/2, huge, tiny, subnormal), each point enclosure at most 4 ulps wide (sin and cos, by `sincos_points` up to
    2^19: 24); unbounded ends give the limits."""
    fn, ref = _ELEMENTARY[name]
    pi = float(np.pi)
    x = np.array([pi, pi / 2, 2 * pi, 1e22, 1e300, 355.0, 1e-300, 5e-324, 0.3, 0.1, 7.0, 100.0, 700.0, 1e5])
    if name not in ("log",):
        x = np.concatenate([x, -x])
    bk = SoundIntervalBackend(1)
    lo, hi = bk._fn_bounds(fn, x)
    for xi, li, hi_ in zip(x, lo, hi):
        v = ref(D(float(xi)))
        assert D(float(li)) <= v <= D(float(hi_)), (name, xi, li, hi_, v)
        if np.isfinite(li) and np.isfinite(hi_):
            ulps = 24 if name in ("sin", "cos") and abs(xi) <= 2.0**19 else 4
            assert _ulps_apart(li, hi_) <= ulps, (name, xi, li, hi_)
    # the ends of unbounded intervals: the exact IEEE limits (sin and cos: NaN, which the rule widens to [-1, 1])
    inf = np.array([-np.inf, np.inf])
    lo, hi = bk._fn_bounds(fn, inf if name != "log" else inf[1:])
    want = {"exp": [0.0, np.inf], "tanh": [-1.0, 1.0], "asinh": [-np.inf, np.inf], "log": [np.inf]}.get(name)
    if want is not None:
        assert lo.tolist() == want and hi.tolist() == want
    else:
        r = getattr(bk, name)(bk.from_bounds(np.array([[-np.inf, 0.1]]), np.array([[0.2, np.inf]])))
        assert r.lo.tolist() == [[-1.0, -1.0]] and r.hi.tolist() == [[1.0, 1.0]]


def _ulps_apart(a, b, cap=100):
    n = 0
    while a < b and n <= cap:
        a, n = np.nextafter(a, np.inf), n + 1
    return n


def test_vectorized_sin_cos_enclose_the_true_values():
    """`sincos_points` (Cody-Waite reduction and Taylor polynomials in numpy intervals): the 60-digit sin and
    cos lie inside at random arguments and at the floats nearest multiples of pi/2 (and their neighbours), each
    enclosure at most 24 ulps wide; arguments past 2^19 and non-finite ones are left to arb, and the backend's
    answer for them still holds."""
    import mpmath

    from pbctune._rigorous._interval_sound import sincos_points

    rng = np.random.default_rng(17)
    k = np.arange(-300, 300) * (np.pi / 2)
    x = np.concatenate(
        [rng.uniform(-10, 10, 1500), rng.uniform(-5e5, 5e5, 300), k, np.nextafter(k, np.inf), [0.0, 1e-300, 2.0**19]]
    )
    s_lo, s_hi, c_lo, c_hi, ok = sincos_points(x)
    assert ok.all()
    with mpmath.workprec(200):
        for i, xi in enumerate(x.tolist()):
            s, c = mpmath.sin(mpmath.mpf(xi)), mpmath.cos(mpmath.mpf(xi))
            assert s_lo[i] <= s <= s_hi[i] and c_lo[i] <= c <= c_hi[i], xi
            assert _ulps_apart(s_lo[i], s_hi[i]) <= 24 and _ulps_apart(c_lo[i], c_hi[i]) <= 24, xi
    far = np.array([2.0**19 + 1.0, 1e22, np.inf, np.nan])
    assert not sincos_points(far)[-1].any()
    lo, hi = SoundIntervalBackend(1)._fn_bounds(np.sin, far[:2])
    with mpmath.workprec(200):
        for xi, li, hi_ in zip(far[:2].tolist(), lo, hi):
            assert li <= mpmath.sin(mpmath.mpf(xi)) <= hi_


def test_sound_backend_refuses_a_function_it_cannot_prove():
    with pytest.raises(TypeError, match="no arb counterpart"):
        SoundIntervalBackend(1)._fn_bounds(np.arctan, np.array([0.5]))


def test_repeated_equations_are_run_once_with_the_same_enclosures(monkeypatch):
    """Common subexpressions (`_plan_uncached`): a traced Hessian repeats ``sin`` and products of the same inputs;
    the shared plan runs fewer equations and gives bit-identical enclosures to running every equation."""
    from pbctune._rigorous import _subprogram as _jaxpr

    def f(z):
        return jnp.sin(z[0]) * jnp.cos(z[1]) ** 2 + 9.81 * jnp.sin(z[0]) * z[1] + jnp.sin(z[0]) * jnp.sin(z[0])

    J = make_closed_jaxpr(jax.hessian(f), jnp.zeros(2))
    shared, _ = _jaxpr._plan_uncached(J.jaxpr, J.jaxpr.outvars)
    every, _ = _jaxpr._plan_uncached(J.jaxpr, J.jaxpr.outvars, share=False)
    assert len(shared) < 0.8 * len(every), (len(shared), len(every))
    rng = np.random.default_rng(0)
    lo = rng.uniform(-2, 2, (64, 2))
    hi = lo + rng.uniform(0, 0.3, (64, 2))
    out = {}
    for share in (True, False):
        _jaxpr._LIVE.clear()
        monkeypatch.setattr(_jaxpr, "_plan_uncached", lambda j, w, s=share, f=_jaxpr._plan_uncached: f(j, w, s))
        bk = SoundIntervalBackend(64)
        (H,) = evaluate(J, bk, [bk.from_bounds(lo, hi)])
        out[share] = bk.bounds(H)
        monkeypatch.undo()
    _jaxpr._LIVE.clear()
    for a, b in zip(out[True], out[False]):
        assert np.array_equal(a, b)
    # and they enclose the true Hessian at points of the boxes
    z = lo + rng.uniform(0, 1, lo.shape) * (hi - lo)
    Ht = np.asarray(jax.vmap(jax.hessian(f))(z))
    assert np.all((out[True][0] <= Ht) & (Ht <= out[True][1]))

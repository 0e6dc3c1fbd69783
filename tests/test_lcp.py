"""Tests for flexcontact.lcp against independent NumPy/SciPy references."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

import flexcontact as fc
import flexcontact.lcp  # noqa: F401  (binds fc.lcp)

STATUS = fc.lcp.STATUS
SIZES = [1, 2, 3, 5, 8]


# ----------------------------------------------------------------------------- helpers


def spd_matrix(rng, m):
    """Symmetric positive definite: A A^T + I (a P-matrix)."""
    A = rng.normal(size=(m, m))
    return A @ A.T + np.eye(m)


def pd_nonsymmetric_matrix(rng, m):
    """Nonsymmetric with positive definite symmetric part (hence a P-matrix)."""
    B = rng.normal(size=(m, m))
    C = rng.normal(size=(m, m))
    return B @ B.T / m + (C - C.T) + 0.5 * np.eye(m)


def assert_solves_lcp(M, q, z, atol=1e-9):
    """Independent NumPy check of z >= 0, w >= 0 and z_i w_i = 0."""
    M = np.asarray(M, dtype=float)
    q = np.asarray(q, dtype=float)
    z = np.asarray(z, dtype=float)
    w = M @ z + q
    scale = 1.0 + np.max(np.abs(q))
    assert np.all(np.isfinite(z))
    assert np.all(z >= -atol * scale), z
    assert np.all(w >= -atol * scale), w
    assert np.all(np.abs(z * w) <= atol * scale * (1.0 + np.abs(z) + np.abs(w))), (z, w)


def reference_enumeration(M, q, atol=1e-10):
    """All solutions of the LCP found by trying every support, in plain NumPy."""
    m = len(q)
    found = []
    for k in range(m + 1):
        for S in itertools.combinations(range(m), k):
            S = list(S)
            z = np.zeros(m)
            if S:
                sub = M[np.ix_(S, S)]
                if abs(np.linalg.det(sub)) < 1e-12:
                    continue
                z[S] = np.linalg.solve(sub, -q[S])
            w = M @ z + q
            if np.all(z >= -atol) and np.all(w >= -atol):
                found.append(z)
    return found


def reference_qp(M, q):
    """For SPD M the LCP is the KKT system of min 0.5 z'Mz + q'z over z >= 0.

    With M = L L^T this is the nonnegative least-squares problem
    min ||L^T z + L^{-1} q|| over z >= 0, solved by scipy's active-set NNLS.
    """
    L = np.linalg.cholesky(M)
    b = -scipy.linalg.solve_triangular(L, q, lower=True)
    z, _ = scipy.optimize.nnls(L.T, b)
    return z


def lp_feasible(M, q):
    """Whether some z >= 0 has M z + q >= 0 (scipy linprog, independent of the code)."""
    m = len(q)
    res = scipy.optimize.linprog(
        np.zeros(m), A_ub=-M, b_ub=q, bounds=[(0, None)] * m, method="highs"
    )
    return res.status == 0


def methods_for(M):
    """PGS is only promised to converge for symmetric positive definite M."""
    if np.allclose(M, M.T) and np.all(np.linalg.eigvalsh(M) > 0):
        return fc.lcp.METHODS
    return ("enumeration", "lemke")


# ------------------------------------------------------------------------ public API


def test_public_api():
    assert fc.lcp.METHODS == ("enumeration", "lemke", "pgs")
    assert int(STATUS.SOLVED) == 0
    assert int(STATUS.NO_SOLUTION) == 1
    assert int(STATUS.MAX_ITERATIONS) == 2
    assert int(STATUS.NONFINITE) == 3
    sol = fc.lcp.solve(np.eye(2), np.array([-1.0, 2.0]))
    assert isinstance(sol, fc.lcp.LCPSolution)
    assert sol.z.shape == (2,) and sol.w.shape == (2,)
    assert sol.z.dtype == jnp.float64 and sol.w.dtype == jnp.float64
    assert sol.status.shape == () and sol.status.dtype == jnp.int32
    assert sol.residual.shape == () and sol.residual.dtype == jnp.float64
    assert sol.iterations.shape == () and sol.iterations.dtype == jnp.int32
    np.testing.assert_array_equal(sol.z, [1.0, 0.0])
    np.testing.assert_array_equal(sol.w, [0.0, 2.0])
    # method=None is Lemke; per-method functions match solve(...).
    for name, fn in [
        ("lemke", fc.lcp.lemke),
        ("pgs", fc.lcp.pgs),
        ("enumeration", fc.lcp.enumeration),
    ]:
        s = fn([[2, 1], [1, 2]], [-1, -1])
        np.testing.assert_allclose(s.z, [1 / 3, 1 / 3], atol=1e-11)
        t = fc.lcp.solve(jnp.array([[2.0, 1.0], [1.0, 2.0]]), jnp.array([-1.0, -1.0]), name)
        np.testing.assert_allclose(s.z, t.z, atol=0)


# -------------------------------------------------------------- random P-matrix problems


@pytest.mark.parametrize("m", SIZES)
@pytest.mark.parametrize("kind", ["spd", "nonsymmetric"])
def test_random_p_matrix_problems(m, kind):
    rng = np.random.default_rng(1000 * m + (kind == "spd"))
    for _ in range(3):
        M = spd_matrix(rng, m) if kind == "spd" else pd_nonsymmetric_matrix(rng, m)
        q = 2.0 * rng.normal(size=m)
        if kind == "spd":
            ref = reference_qp(M, q)
        else:
            (ref,) = reference_enumeration(M, q)  # a P-matrix LCP has exactly one solution
        sols = {meth: fc.lcp.solve(M, q, meth) for meth in methods_for(M)}
        for meth, sol in sols.items():
            assert int(sol.status) == STATUS.SOLVED, meth
            assert float(sol.residual) <= 1e-10, (meth, float(sol.residual))
            z = np.asarray(sol.z)
            np.testing.assert_allclose(sol.w, M @ z + q, rtol=0, atol=1e-12)
            assert_solves_lcp(M, q, z, atol=1e-10)
            np.testing.assert_allclose(z, ref, rtol=0, atol=1e-8, err_msg=meth)
        for a, b in itertools.combinations(sols.values(), 2):
            np.testing.assert_allclose(a.z, b.z, rtol=0, atol=1e-9)


def test_spd_against_scipy_minimize():
    """The QP characterisation once more, with a generic bounded minimiser."""
    rng = np.random.default_rng(7)
    M = spd_matrix(rng, 5)
    q = 2.0 * rng.normal(size=5)
    res = scipy.optimize.minimize(
        lambda z: 0.5 * z @ M @ z + q @ z,
        np.zeros(5),
        jac=lambda z: M @ z + q,
        bounds=[(0, None)] * 5,
        method="L-BFGS-B",
        options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10_000},
    )
    for meth in fc.lcp.METHODS:
        np.testing.assert_allclose(fc.lcp.solve(M, q, meth).z, res.x, atol=1e-6)


def test_lemke_larger_than_enumeration_limit():
    rng = np.random.default_rng(3)
    m = 13
    M = spd_matrix(rng, m)
    q = rng.normal(size=m)
    sol = fc.lcp.lemke(M, q)
    assert int(sol.status) == STATUS.SOLVED
    np.testing.assert_allclose(sol.z, reference_qp(M, q), atol=1e-8)
    assert_solves_lcp(M, q, sol.z, atol=1e-10)


# ------------------------------------------------------------------- degenerate problems


DEGENERATE = {
    "q_nonnegative": (np.array([[1.0, -3.0], [2.0, 1.0]]), np.array([0.5, 0.0]), [0.0, 0.0]),
    "q_zero": (
        np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 1.0], [0.0, 1.0, 2.0]]),
        np.zeros(3),
        [0, 0, 0],
    ),
    "zero_row_col": (np.array([[0.0, 0.0], [0.0, 2.0]]), np.array([0.0, -1.0]), [0.0, 0.5]),
    "ones_plus_identity_ties": (np.ones((5, 5)) + np.eye(5), -np.ones(5), [1 / 6] * 5),
    "identity_all_tied": (np.eye(5), -np.ones(5), [1.0] * 5),
    "cyclic_p_matrix_ties": (
        np.array([[1.0, 2.0, 0.0], [0.0, 1.0, 2.0], [2.0, 0.0, 1.0]]),
        -np.ones(3),
        [1 / 3] * 3,
    ),
    "singular_psd_ties": (np.ones((3, 3)), -np.ones(3), None),
    "singular_psd_ray_of_solutions": (
        np.array([[1.0, -1.0], [-1.0, 1.0]]),
        np.array([-1.0, 1.0]),
        None,
    ),
    "degenerate_basis_zero_z_and_w": (
        np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 1.0, 2.0]]),
        np.array([-1.0, -1.0, -2.0]),
        None,
    ),
}


@pytest.mark.parametrize("name", list(DEGENERATE))
def test_degenerate_problems(name):
    M, q, expected = DEGENERATE[name]
    for meth in methods_for(M):
        sol = fc.lcp.solve(M, q, meth)
        assert int(sol.status) == STATUS.SOLVED, (name, meth)
        assert float(sol.residual) <= 1e-10
        assert_solves_lcp(M, q, sol.z, atol=1e-10)
        if expected is not None:
            np.testing.assert_allclose(sol.z, expected, atol=1e-9, err_msg=meth)


def test_ill_conditioned_spd_with_large_solution():
    """cond(M) ~ 1e7 and |z| ~ 1e6: round-off makes |w| ~ 1e-9 on the support, which
    must still count as solved (it is tiny relative to |M| |z|)."""
    rng = np.random.default_rng(0)
    n_large = 0
    for _ in range(6):
        m = 8
        A = rng.normal(size=(m, m // 2))
        M = A @ A.T + 1e-6 * np.eye(m)
        q = rng.normal(size=m)
        sols = [fc.lcp.lemke(M, q), fc.lcp.enumeration(M, q)]
        for sol in sols:
            assert int(sol.status) == STATUS.SOLVED
            z = np.asarray(sol.z)
            w = M @ z + q
            backward = 1.0 + np.abs(q) + np.abs(M) @ np.abs(z)
            assert np.all(z >= 0)
            assert np.all(np.abs(np.minimum(z, w)) <= 1e-12 * backward.max())
        n_large += np.max(np.abs(sols[0].z)) > 1e4
        np.testing.assert_allclose(sols[0].z, sols[1].z, rtol=1e-6, atol=1e-6)
    assert n_large > 0


def test_lemke_trivial_case_takes_no_pivots():
    rng = np.random.default_rng(11)
    M = rng.normal(size=(4, 4))  # arbitrary, even indefinite: q >= 0 makes z = 0 a solution
    q = np.abs(rng.normal(size=4))
    sol = fc.lcp.lemke(M, q)
    assert int(sol.status) == STATUS.SOLVED
    assert int(sol.iterations) == 0
    np.testing.assert_array_equal(sol.z, np.zeros(4))
    np.testing.assert_array_equal(sol.w, q)


def test_lemke_degenerate_integer_psd_problems_match_lp_feasibility():
    """For PSD (copositive-plus) M, Lemke with anti-cycling solves iff the LCP is feasible.

    Small-integer rank-deficient M and q in {-1, 0, 1} make ties and zero pivots
    common; feasibility is decided independently by linprog.
    """
    rng = np.random.default_rng(5)
    n, m = 120, 4
    B = rng.integers(-1, 2, size=(n, m, 2)).astype(float)
    Ms = B @ np.swapaxes(B, 1, 2)
    qs = rng.integers(-1, 2, size=(n, m)).astype(float)
    lemke = jax.jit(jax.vmap(lambda M, q: fc.lcp.solve(M, q, "lemke")))
    enum = jax.jit(jax.vmap(lambda M, q: fc.lcp.solve(M, q, "enumeration")))
    sl, se = lemke(Ms, qs), enum(Ms, qs)
    n_feasible = 0
    for i in range(n):
        feasible = lp_feasible(Ms[i], qs[i])
        n_feasible += feasible
        expected = STATUS.SOLVED if feasible else STATUS.NO_SOLUTION
        assert int(sl.status[i]) == expected, (i, Ms[i], qs[i])
        assert int(se.status[i]) == expected, (i, Ms[i], qs[i])
        if feasible:
            assert_solves_lcp(Ms[i], qs[i], sl.z[i], atol=1e-10)
            assert_solves_lcp(Ms[i], qs[i], se.z[i], atol=1e-10)
    assert 0 < n_feasible < n  # both outcomes were exercised

    # D M D, D q with a positive diagonal D has the same solvability, but its ties
    # are no longer exact in floating point.
    D = np.exp(rng.uniform(-2.3, 2.3, size=(n, m)))
    Ms_scaled = 0.1 * D[:, :, None] * Ms * D[:, None, :]
    qs_scaled = 0.3 * D * qs
    ss = lemke(Ms_scaled, qs_scaled)
    np.testing.assert_array_equal(ss.status, sl.status)
    for i in np.flatnonzero(np.asarray(ss.status) == STATUS.SOLVED):
        assert_solves_lcp(Ms_scaled[i], qs_scaled[i], ss.z[i], atol=1e-10)


# --------------------------------------------------------------------- no solution


INFEASIBLE = {
    "negative_scalar": (np.array([[-1.0]]), np.array([-1.0])),
    "zero_matrix": (np.zeros((2, 2)), np.array([-1.0, 1.0])),
    "psd_contradictory": (np.array([[1.0, -1.0], [-1.0, 1.0]]), np.array([-1.0, -1.0])),
    # Singular in exact arithmetic but not in floating point: the full-support
    # solve returns z ~ 1e16 (both positive) with w = O(1) wrong; a check scaled
    # only by |M| |z| would accept it.
    "numerically_singular_psd": (np.array([[0.1, -0.3], [-0.3, 0.9]]), np.array([-1.0, -1.0])),
}


@pytest.mark.parametrize("name", list(INFEASIBLE))
def test_infeasible_problems(name):
    M, q = INFEASIBLE[name]
    assert not lp_feasible(M, q)
    for meth in ("lemke", "enumeration"):
        sol = fc.lcp.solve(M, q, meth)
        assert int(sol.status) == STATUS.NO_SOLUTION, meth
        # The reported residual is honest: z cannot be a solution.
        w = M @ np.asarray(sol.z) + q
        np.testing.assert_allclose(sol.w, w, atol=1e-14)
        assert float(sol.residual) == pytest.approx(np.max(np.abs(np.minimum(sol.z, w))))
        assert float(sol.residual) > 0.1
    assert int(fc.lcp.pgs(M, q).status) != STATUS.SOLVED


def test_pgs_nonpositive_diagonal_is_not_applicable():
    M = np.array([[0.0, 0.0], [0.0, 2.0]])
    sol = fc.lcp.pgs(M, np.array([0.0, -1.0]))
    assert int(sol.status) == STATUS.NO_SOLUTION
    # ...unless z = 0 already solves it.
    sol = fc.lcp.pgs(M, np.array([0.0, 1.0]))
    assert int(sol.status) == STATUS.SOLVED


def test_solved_status_is_never_wrong_on_general_matrices():
    """Indefinite random M: whatever a method claims as SOLVED must verify."""
    rng = np.random.default_rng(9)
    n_solved = {meth: 0 for meth in fc.lcp.METHODS}
    for m in (2, 3, 4):
        for _ in range(15):
            M = rng.normal(size=(m, m))
            q = rng.normal(size=m)
            has_solution = bool(reference_enumeration(M, q))
            for meth in fc.lcp.METHODS:
                sol = fc.lcp.solve(M, q, meth)
                if int(sol.status) == STATUS.SOLVED:
                    n_solved[meth] += 1
                    assert_solves_lcp(M, q, sol.z, atol=1e-10)
            enum_status = int(fc.lcp.enumeration(M, q).status)
            assert enum_status == (STATUS.SOLVED if has_solution else STATUS.NO_SOLUTION)
    assert n_solved["lemke"] > 0 and n_solved["enumeration"] > 0


# ----------------------------------------------------------------------- non-finite


@pytest.mark.parametrize("method", fc.lcp.METHODS)
@pytest.mark.parametrize("where", ["M_nan", "q_inf"])
def test_nonfinite_input(method, where):
    M = np.array([[2.0, 1.0], [1.0, 2.0]])
    q = np.array([-1.0, -1.0])
    if where == "M_nan":
        M[0, 1] = np.nan
    else:
        q[1] = np.inf
    sol = fc.lcp.solve(M, q, method)
    assert int(sol.status) == STATUS.NONFINITE
    assert np.all(np.isnan(sol.z))


# -------------------------------------------------------------------- jit and vmap


@pytest.mark.parametrize("method", fc.lcp.METHODS)
def test_jit_vmap_batch(method):
    rng = np.random.default_rng(42)
    n, m = 64, 4
    Ms = np.stack([spd_matrix(rng, m) for _ in range(n)])
    qs = 2.0 * rng.normal(size=(n, m))
    f = jax.vmap(jax.jit(lambda M, q: fc.lcp.solve(M, q, method=method)))
    sol = f(jnp.asarray(Ms), jnp.asarray(qs))
    assert sol.z.shape == (n, m) and sol.status.shape == (n,)
    np.testing.assert_array_equal(sol.status, np.zeros(n))
    assert float(jnp.max(sol.residual)) <= 1e-10
    for i in range(0, n, 8):
        np.testing.assert_allclose(sol.z[i], reference_qp(Ms[i], qs[i]), atol=1e-8)


def test_vmap_mixed_batch_statuses():
    """Batch members finish independently: solvable, infeasible and non-finite."""
    Ms = np.array([[[2.0, 1.0], [1.0, 2.0]], np.zeros((2, 2)), [[np.nan, 0.0], [0.0, 1.0]]])
    qs = np.array([[-1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
    for method in ("lemke", "enumeration"):
        sol = jax.jit(jax.vmap(lambda M, q, method=method: fc.lcp.solve(M, q, method)))(Ms, qs)
        np.testing.assert_array_equal(sol.status, [0, 1, 3])
        np.testing.assert_allclose(sol.z[0], [1 / 3, 1 / 3], atol=1e-12)


# -------------------------------------------------------------------- input checks


@pytest.mark.parametrize(
    ("M", "q", "match"),
    [
        (np.zeros((2, 3)), np.zeros(2), r"M\.shape=\(2, 3\), q\.shape=\(2,\)"),
        (np.zeros((2, 2)), np.zeros(3), r"M\.shape=\(2, 2\), q\.shape=\(3,\)"),
        (np.zeros(2), np.zeros(2), r"M\.shape=\(2,\)"),
        (np.zeros((2, 2)), np.zeros((2, 1)), r"q\.shape=\(2, 1\)"),
        (np.zeros((0, 0)), np.zeros(0), r"m >= 1"),
    ],
)
def test_bad_shapes_raise(M, q, match):
    for method in fc.lcp.METHODS:
        with pytest.raises(ValueError, match=match):
            fc.lcp.solve(M, q, method)
        # Raised while tracing, i.e. before anything is compiled.
        with pytest.raises(ValueError, match=match):
            jax.jit(lambda M, q, method=method: fc.lcp.solve(M, q, method))(M, q)


def test_bad_shapes_raise_inside_vmap():
    with pytest.raises(ValueError, match=r"M\.shape=\(2, 3\)"):
        jax.vmap(fc.lcp.solve)(np.zeros((4, 2, 3)), np.zeros((4, 2)))


@pytest.mark.parametrize("method", ["newton", "LEMKE", 3])
def test_unknown_method_raises(method):
    with pytest.raises(ValueError, match=r"method.*enumeration.*lemke.*pgs"):
        fc.lcp.solve(np.eye(2), np.zeros(2), method)


def test_enumeration_size_limit():
    m = 13
    with pytest.raises(ValueError, match=r"m <= 12.*m=13"):
        fc.lcp.solve(np.eye(m), np.zeros(m), "enumeration")
    assert int(fc.lcp.solve(np.eye(m), -np.ones(m), "lemke").status) == STATUS.SOLVED


@pytest.mark.parametrize("tol", [0.0, -1e-3, float("nan"), float("inf"), "small", None])
def test_bad_tol_raises(tol):
    for method in fc.lcp.METHODS:
        with pytest.raises(ValueError, match=r"tol"):
            fc.lcp.solve(np.eye(2), np.zeros(2), method, tol=tol)


@pytest.mark.parametrize("max_iter", [0, -5, 1.5, True, "10"])
def test_bad_max_iter_raises(max_iter):
    for method in fc.lcp.METHODS:
        with pytest.raises(ValueError, match=r"max_iter"):
            fc.lcp.solve(np.eye(2), np.zeros(2), method, max_iter=max_iter)


# --------------------------------------------------------------------- iteration caps


def test_pgs_max_iterations():
    M = np.array([[4.0, 1.0, 1.0], [1.0, 3.0, 1.0], [1.0, 1.0, 2.0]])
    q = np.array([-1.0, -2.0, -1.5])
    capped = fc.lcp.pgs(M, q, max_iter=1)
    assert int(capped.status) == STATUS.MAX_ITERATIONS
    assert int(capped.iterations) == 1
    assert float(capped.residual) > 1e-3
    full = fc.lcp.pgs(M, q)
    assert int(full.status) == STATUS.SOLVED
    assert int(full.iterations) > 1
    np.testing.assert_allclose(full.z, reference_qp(M, q), atol=1e-9)


def test_lemke_and_enumeration_max_iterations():
    M = np.array([[2.0, 1.0], [1.0, 2.0]])
    q = np.array([-1.0, -1.0])
    assert int(fc.lcp.lemke(M, q).iterations) == 3
    assert int(fc.lcp.lemke(M, q, max_iter=2).status) == STATUS.MAX_ITERATIONS
    # The solution has full support, the last of the 4 supports in size order.
    assert int(fc.lcp.enumeration(M, q).iterations) == 4
    assert int(fc.lcp.enumeration(M, q, max_iter=3).status) == STATUS.MAX_ITERATIONS


@pytest.mark.parametrize("M, q", [
    ([[-1.434, 0.64], [0.754, -0.959]], [0.562, -0.292]),
    ([[-0.291, 0.294, -1.51], [0.644, -0.23, 0.359], [-0.34, 0.32, -1.073]],
     [1.189, -1.704, -1.039]),
])
def test_default_method_finds_a_solution_where_lemke_ends_on_a_ray(M, q):
    """Lemke's ray termination is no proof of infeasibility for these M (neither P nor
    copositive-plus): the default method falls back to enumeration, and its answer is
    checked here against the definition of the LCP with NumPy."""
    M, q = np.asarray(M), np.asarray(q)
    assert int(fc.lcp.solve(M, q, "lemke").status) == fc.lcp.STATUS.NO_SOLUTION
    sol = fc.lcp.solve(M, q)
    assert int(sol.status) == fc.lcp.STATUS.SOLVED
    z = np.asarray(sol.z)
    w = M @ z + q
    assert np.all(z >= -1e-12) and np.all(w >= -1e-12) and abs(z @ w) < 1e-12


def test_default_method_reports_no_solution_only_when_none_exists():
    # z >= 0 with w = -z - 1 >= 0 has no solution: every method must say so
    sol = fc.lcp.solve(-np.eye(2), -np.ones(2))
    assert int(sol.status) == fc.lcp.STATUS.NO_SOLUTION

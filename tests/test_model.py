"""Model tests: the inertia matrix against the closed form, Property 1 and (11)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexcontact as fc
from flexcontact.model import PlanarArm, paper_arm, paper_flexible_arm


def paper_mass_closed_form(x2, m1=1.0, m2=1.0, l1=0.5, l2=0.5, i1=0.5, i2=0.5):
    """The formula of the scenario notes (link angles, X2 relative to link 1)."""
    c = np.cos(x2)
    m11 = m1 * l1**2 / 4 + i1 + i2 + m2 * (l1**2 + l2**2 / 4 + l1 * l2 * c)
    m12 = i2 + m2 * l2**2 / 4 + m2 * l1 * l2 * c / 2
    m22 = i2 + m2 * l2**2 / 4
    return np.array([[m11, m12], [m12, m22]])


def four_link():
    return PlanarArm([0.4, 0.3, 0.25, 0.2], [1.2, 0.9, 0.7, 0.4], [0.2, 0.1, 0.15, 0.05],
                     [0.02, 0.015, 0.01, 0.005], gravity=9.81)


ARMS = {"2-link (report)": paper_arm, "4-link": four_link}


def test_paper_mass_matrix_matches_formula():
    arm = paper_arm()
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 2)
        np.testing.assert_allclose(arm.mass_matrix(jnp.asarray(q)),
                                   paper_mass_closed_form(q[1]), rtol=1e-13, atol=1e-14)


def test_paper_gravity_matches_potential_of_centres_of_mass():
    # G = dV/dq with V = g (m1 y_c1 + m2 y_c2); closed form of the two-link arm.
    arm = paper_arm()
    q = np.array([0.7, -1.1])
    g, m1, m2, l1, lc = 9.8, 1.0, 1.0, 0.5, 0.25
    g1 = g * (m1 * lc * np.cos(q[0]) + m2 * (l1 * np.cos(q[0]) + lc * np.cos(q[0] + q[1])))
    g2 = g * m2 * lc * np.cos(q[0] + q[1])
    np.testing.assert_allclose(arm.gravity_force(jnp.asarray(q)), [g1, g2], rtol=1e-13)


def test_end_effector_and_jacobian():
    arm = paper_arm()
    q = jnp.array([1.5, -0.9])
    x = 0.5 * np.cos(1.5) + 0.5 * np.cos(0.6)
    y = 0.5 * np.sin(1.5) + 0.5 * np.sin(0.6)
    np.testing.assert_allclose(arm.end_effector(q), [x, y], rtol=1e-14)
    jac = np.array([[-0.5 * np.sin(1.5) - 0.5 * np.sin(0.6), -0.5 * np.sin(0.6)],
                    [0.5 * np.cos(1.5) + 0.5 * np.cos(0.6), 0.5 * np.cos(0.6)]])
    np.testing.assert_allclose(arm.end_effector_jacobian(q), jac, rtol=1e-13)


@pytest.mark.parametrize("name", list(ARMS))
def test_property_1_skew_symmetry(name):
    """dM/dt - 2C is skew-symmetric and dM/dt = C + C^T (Property 1)."""
    arm = ARMS[name]()
    n = arm.ndof
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = jnp.asarray(rng.uniform(-np.pi, np.pi, n))
        v = jnp.asarray(rng.normal(size=n) * 2)
        # dM/dt by central finite differences along v: independent of the AD path.
        eps = 1e-6
        mdot = (np.asarray(arm.mass_matrix(q + eps * v)) - np.asarray(arm.mass_matrix(q - eps * v))
                ) / (2 * eps)
        c = np.asarray(arm.coriolis_matrix(q, v))
        n_mat = mdot - 2 * c
        np.testing.assert_allclose(n_mat, -n_mat.T, atol=1e-8)
        np.testing.assert_allclose(mdot, c + c.T, atol=1e-8)


@pytest.mark.parametrize("name", list(ARMS))
def test_property_11_symmetry_in_velocities(name):
    """C(X, Y) Z = C(X, Z) Y (11)."""
    arm = ARMS[name]()
    n = arm.ndof
    rng = np.random.default_rng(2)
    for _ in range(10):
        q, y, z = (jnp.asarray(rng.normal(size=n)) for _ in range(3))
        np.testing.assert_allclose(arm.coriolis_matrix(q, y) @ z, arm.coriolis_matrix(q, z) @ y,
                                   rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", list(ARMS))
def test_coriolis_force_matches_christoffel(name):
    arm = ARMS[name]()
    rng = np.random.default_rng(3)
    q, v = (jnp.asarray(rng.normal(size=arm.ndof)) for _ in range(2))
    np.testing.assert_allclose(arm.coriolis_force(q, v), arm.coriolis_matrix(q, v) @ v,
                               rtol=1e-12, atol=1e-12)


def test_paper_coriolis_force_matches_closed_form():
    """C(q, v) v of the two-link arm: with h = m2 l1 lc2 sin q2, (-h v2 (2 v1 + v2), h v1^2)."""
    arm = paper_arm()
    rng = np.random.default_rng(4)
    for _ in range(10):
        q, v = rng.uniform(-np.pi, np.pi, 2), rng.normal(size=2) * 3
        h = 1.0 * 0.5 * 0.25 * np.sin(q[1])
        expect = [-h * v[1] * (2 * v[0] + v[1]), h * v[0] ** 2]
        np.testing.assert_allclose(arm.coriolis_force(jnp.asarray(q), jnp.asarray(v)), expect,
                                   rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name", list(ARMS))
def test_arm_christoffel_matches_derivatives_of_mass_matrix(name):
    """The arm's Gamma and C v (from the centres' Jacobian and Hessian) against (9) and
    C v of the general model, which differentiate M itself."""
    arm = ARMS[name]()
    rng = np.random.default_rng(5)
    for _ in range(5):
        q, v = (jnp.asarray(rng.normal(size=arm.ndof)) for _ in range(2))
        np.testing.assert_allclose(arm.christoffel(q), fc.model.RigidModel.christoffel(arm, q),
                                   rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(arm.coriolis_force(q, v),
                                   fc.model.RigidModel.coriolis_force(arm, q, v),
                                   rtol=1e-12, atol=1e-13)


def test_energy_conservation_identity():
    """d/dt (T + V) = v . (free force + M' v/2 ... ) vanishes: v^T (-(Cv + G)) + dT/dt + dV/dt = 0.

    With a = M^-1 f, dE/dt = v^T M a + 1/2 v^T Mdot v + G^T v = 0 for an
    unforced rigid arm (Property 1 in action).
    """
    arm = four_link()
    rng = np.random.default_rng(4)
    q, v = (jnp.asarray(rng.normal(size=4)) for _ in range(2))

    def energy_rate(q, v):
        a = jnp.linalg.solve(arm.mass_matrix(q), arm.free_force(q, v))
        return jax.jvp(arm.total_energy, (q, v), (v, a))[1]

    assert abs(float(energy_rate(q, v))) < 1e-11


def test_flexible_blocks():
    fx = paper_flexible_arm()
    q = jnp.array([0.3, -0.4, 0.35, -0.38])
    v = jnp.array([0.1, 0.2, -0.3, 0.4])
    m = np.asarray(fx.mass_matrix(q))
    np.testing.assert_allclose(m[:2, :2], paper_mass_closed_form(-0.4), rtol=1e-13)
    np.testing.assert_allclose(m[2:, 2:], np.diag([0.1, 0.1]))
    np.testing.assert_allclose(m[:2, 2:], 0.0)
    k = 2000.0
    rigid = fx.rigid
    f = np.asarray(fx.free_force(q, v))
    x, th = np.asarray(q[:2]), np.asarray(q[2:])
    expect_link = -(np.asarray(rigid.coriolis_force(q[:2], v[:2]) + rigid.gravity_force(q[:2]))
                    ) + k * (th - x)
    np.testing.assert_allclose(f[:2], expect_link, rtol=1e-12)
    np.testing.assert_allclose(f[2:], k * (x - th), rtol=1e-12)
    np.testing.assert_allclose(fx.input_matrix(), np.vstack([np.zeros((2, 2)), np.eye(2)]))


@pytest.mark.parametrize(
    "build, field",
    [
        (lambda: PlanarArm([0.5, 0.5], [1.0, -1.0]), "masses"),
        (lambda: PlanarArm([0.5, -0.5], [1.0, 1.0]), "lengths"),
        (lambda: PlanarArm([0.5, 0.5], [1.0, 1.0, 1.0]), "masses"),
        (lambda: paper_flexible_arm(stiffness=-5.0), "stiffness"),
        (lambda: paper_flexible_arm(motor_inertia=(0.1, 0.0)), "motor_inertia"),
        (lambda: fc.model.FlexibleJointModel(paper_arm(), [[1.0, 2.0], [0.0, 1.0]], [1, 1]),
         "symmetric"),
        (lambda: fc.model.ContactSystem(paper_arm(), [fc.model.floor(paper_arm())],
                                        restitution=1.5), "restitution"),
        (lambda: fc.model.ContactSystem(paper_arm(), [fc.model.floor(paper_arm())],
                                        restitution=-0.1), "restitution"),
    ],
)
def test_bad_model_input(build, field):
    with pytest.raises(fc.ConfigError, match=field):
        build()

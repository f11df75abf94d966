"""Reduced-stiffness plasticity: what the bond scaling does to the lattice's moduli, and the
triangle bulk term that restores J2's (dem.plasticity)."""
import math

import numpy as np
import pytest

from dem.bonds import bond_stiffness, bond_triangles, find_bonds
from dem.packing import lattice_packing
from dem.plasticity import secant_factor, triangle_bulk_forces
from dem.stress import lame, virtual_mesh

E, NU, R = 40e6, 0.25, 0.01


def _hex_block():
    poly = [np.array([[0, 0], [0.4, 0], [0.4, 0.3], [0, 0.3]], float)]
    p = lattice_packing(poly, R, fit="none")
    pairs = find_bonds(p.position, p.radius, 0.2 * R)
    mesh = virtual_mesh(p.position, p.radius, 0.2 * R)
    return p.position, pairs, mesh


def _energy_density(X, pairs, mesh, strain, f, bulk):
    """Energy per unit area (Pa) of the homogeneous small strain `strain` (2x2) on the
    block: bonds kn f (each bond weighted by (its triangles) / 2, so that the sum is the
    energy of the triangles' area exactly) plus the triangle term (1 - f) bulk."""
    kn, ks = bond_stiffness("griffiths-mustoe", E, NU)
    assert ks == 0.0
    x = X @ (np.eye(2) + strain).T
    d0 = X[pairs[:, 1]] - X[pairs[:, 0]]
    d = x[pairs[:, 1]] - x[pairs[:, 0]]
    u = np.hypot(*d.T) - np.hypot(*d0.T)
    w = (bond_triangles(pairs, mesh.triangles) >= 0).sum(axis=1) / 2.0
    e = float(np.sum(w * 0.5 * kn * f * u * u))
    if bulk:
        kb = np.full(mesh.triangles.shape[0], (1.0 - f) * bulk)
        e += triangle_bulk_forces(np.ascontiguousarray(x), mesh.triangles, mesh.area, kb, np.zeros_like(x))
    return e / mesh.area.sum()


@pytest.mark.parametrize("f", [1.0, 0.3, 0.01])
def test_bulk_term_keeps_K_while_the_bonds_lose_shear(f):
    """Hexagonal Griffiths-Mustoe lattice (nu = 0.25, ks = 0), every bond scaled by f.

    Exact values (small strain, plane strain, energy density 1/2 lambda tr^2 + mu e:e):
    the lattice alone has lambda = mu = f mu0 (bonds.py: lambda = sqrt3/4 (kn - ks),
    mu = sqrt3/4 (kn + ks)), so the thesis's model scales the bulk with the shear; with
    the triangle term (1 - f) K (K = lambda0 + 2 mu0 / 3) the J2 secant pair is recovered:
    mu_s = f mu0, lambda_s = K - 2 mu_s / 3. Tolerance 1e-3: strain 1e-5 (geometric
    nonlinearity ~1e-5) on a regular lattice, where the moduli are exact.
    """
    X, pairs, mesh = _hex_block()
    mu0, lam0 = lame(E, NU)
    K = lam0 + 2 * mu0 / 3
    eps = 1e-5
    vol = eps * np.eye(2)                      # tr = 2 eps, e:e = 2 eps^2
    shear = eps * np.array([[0, 1], [1, 0]])   # tr = 0, e:e = 2 eps^2
    # literal thesis model: both moduli x f
    assert _energy_density(X, pairs, mesh, vol, f, 0.0) / (eps ** 2 * (2 * f * lam0 + 2 * f * mu0)) \
        == pytest.approx(1.0, rel=1e-3)
    mu_s = f * mu0
    lam_s = K - 2 * mu_s / 3
    assert _energy_density(X, pairs, mesh, shear, f, K) / (eps ** 2 * 2 * mu_s) == pytest.approx(1.0, rel=1e-3)
    assert _energy_density(X, pairs, mesh, vol, f, K) / (eps ** 2 * (2 * lam_s + 2 * mu_s)) \
        == pytest.approx(1.0, rel=1e-3)


def test_triangle_bulk_forces_are_the_energy_gradient():
    """triangle_bulk_forces returns U = sum A0 k (ln J)^2 / 2 and ADDs -dU/dx: central
    differences (h = 1e-7 m) on a randomly deformed block agree to 1e-5 relative."""
    X, _, mesh = _hex_block()
    rng = np.random.default_rng(1)
    x = X + 0.1 * R * rng.standard_normal(X.shape)
    k = rng.uniform(1e6, 3e7, mesh.triangles.shape[0])
    F = np.zeros_like(x)
    triangle_bulk_forces(x, mesh.triangles, mesh.area, k, F)
    h = 1e-7
    for n in rng.choice(len(x), 5, replace=False):
        for c in (0, 1):
            xp, xm = x.copy(), x.copy()
            xp[n, c] += h
            xm[n, c] -= h
            g = (triangle_bulk_forces(xp, mesh.triangles, mesh.area, k, np.zeros_like(x))
                 - triangle_bulk_forces(xm, mesh.triangles, mesh.area, k, np.zeros_like(x))) / (2 * h)
            assert -g == pytest.approx(F[n, c], rel=1e-5, abs=1e-6 * np.abs(F).max())


def test_secant_factor_is_the_J2_secant_modulus():
    """Hencky deformation theory, uniaxial equivalent: q_trial = 3 mu eps_eq.
    Perfect plasticity: f = sigma_y / q (-> sigma_y / (3 mu eps_eq), never 0 at finite
    strain); linear hardening H: q = (sigma_y + H eps_eq) / (1 + H / 3 mu) (exact)."""
    mu, sy = 16e6, 135e3
    assert secant_factor(0.5 * sy, mu, sy, 0.0) == 1.0
    assert secant_factor(10 * sy, mu, sy, 0.0) == pytest.approx(0.1)
    H = 0.1 * 3 * mu
    q = 10 * sy
    eps = q / (3 * mu)
    # the plastic branch: q_s = sigma_y + H eps_p, eps_p = eps - q_s / (3 mu)
    qs = secant_factor(q, mu, sy, H) * q
    assert qs == pytest.approx(sy + H * (eps - qs / (3 * mu)), rel=1e-12)
    assert math.isclose(secant_factor(sy, mu, sy, H), 1.0)

"""Scene-level checks of the bonded DEM (issue 5): the thesis's scenes through the same code
path as `femdem run SCENE --method dem` (compare.runners.dem_continuum).

Numbers quoted in the docstrings were measured on this machine (numba 0.60, 2 cores) and
are reported in the issue's closing note; the asserts use tolerances argued from the
physics, not from those numbers.
"""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from compare.norms import dominant_period, first_peak
from compare.scene import load_scene

H, L = 0.22885, 3.4          # the cantilever of thesis 5.6.1
BETA1 = 1.8751040687         # first root of cos b cosh b = -1 (Euler-Bernoulli cantilever)


def _cantilever_constants(scene):
    m = scene.material
    EI = m.plane_strain_modulus * H ** 3 / 12.0      # plane strain: E' = E / (1 - nu^2)
    mass = m.rho * H                                  # kg/m
    q = mass * abs(scene.loads.gravity[1])            # N/m
    return EI, mass, q


def euler_bernoulli_uniform_tip(t, EI, m, q, modes=12):
    """Tip displacement (m, positive along the load) of an Euler-Bernoulli cantilever under a
    uniform load q applied suddenly at t = 0: the exact modal series
    u(t) = sum_n a_n (1 - cos w_n t), w_n = beta_n^2 sqrt(EI / (m L^4)) (Clough & Penzien,
    modal superposition; the SDOF of compare.analytical keeps only a Rayleigh mode)."""
    from scipy.optimize import brentq

    x = np.linspace(0.0, L, 4001)
    u = np.zeros_like(t, dtype=float)
    for n in range(modes):
        lo = 1.0 if n == 0 else n * np.pi + 0.5
        b = brentq(lambda z: np.cos(z) * np.cosh(z) + 1.0, lo, lo + (2.0 if n == 0 else 3.0))
        k = b / L
        s = (np.cosh(b) + np.cos(b)) / (np.sinh(b) + np.sin(b))
        phi = np.cosh(k * x) - np.cos(k * x) - s * (np.sinh(k * x) - np.sin(k * x))
        w = b * b * math.sqrt(EI / (m * L ** 4))
        a = q * np.trapz(phi, x) / (m * np.trapz(phi * phi, x)) / w ** 2 * phi[-1]
        u += a * (1.0 - np.cos(w * t))
    return u


def _probe(run_dir, name, quantity):
    with open(run_dir / "probes.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if r["probe"] == name]
    return np.array([float(r["t"]) for r in rows]), np.array([float(r[quantity]) for r in rows])


def _norms(compare_dir, probe, quantity):
    with open(compare_dir / "norms.csv") as fh:
        return {r["metric"]: float(r["value"]) for r in csv.DictReader(fh)
                if r["probe"] == probe and r["quantity"] == quantity}


# ----------------------------------------------------------------------------- cantilever
def test_cantilever_static_tip_deflection():
    """cantilever-gravity-linear, static: tip deflection of the 1062-disc lattice (R = 0.0144 m,
    9 rows x 118) by the exact static solve K d = f (dem.lattice.solve_static) on the lattice
    the dynamic run uses (compare.runners.dem_continuum.static_response: same fit, gamma*,
    calibration, clamp), against Euler-Bernoulli m g L^4 / (8 E' I), E' = E / (1 - nu^2)
    (SPEC 7; thesis 5.6.1): 8.970 mm.

    Tolerance 3% (issue 5). Beam theory itself is off by about +0.5% here (Timoshenko shear
    term E' / (3 kappa G) (H / L)^2 = 0.48%), and the lattice's fit error is of order
    dx / L and dy / H: the 9-row lattice is stretched 2% in y to represent H exactly. Measured
    +0.88% (and -1.4%, +0.5%, -0.4% at R = 0.0288, 0.0072, 0.0036; undistorted 10/20/72-row
    lattices -0.3%, -0.4%, +0.05%). Before the clamp caught both staggered rows (the fitted
    dx > 2 R put every other row's first disc outside 1.5 R), this was +2.65%.
    """
    from compare.runners.dem_continuum import static_response

    scene = load_scene("cantilever-gravity-linear")
    EI, m, q = _cantilever_constants(scene)
    d, u, meta = static_response(scene)
    assert meta["resolution"]["particles"] == 1062
    assert meta["dem_continuum"]["fixed_discs"] == 9          # the first disc of every row
    exact = q * L ** 4 / (8.0 * EI)
    tip = -u[0, 1]                                             # probe A: tip, mid-height
    assert abs(tip / exact - 1.0) < 0.03, (tip, exact)


def test_cantilever_first_period_of_the_lattice():
    """cantilever-gravity-linear: first period of the 1062-disc lattice from its lowest
    eigenvalue (M^-1 K, shift-invert: compare.runners.dem_continuum.first_frequency), against
    the SDOF's w^2 = 162/13 EI / (m L^4) (SPEC 7, Clough & Penzien generalised SDOF): 1.5223 s,
    and the exact Euler-Bernoulli w = 1.8751^2 sqrt(EI / (m L^4)): 1.5284 s.

    The SDOF's Rayleigh mode phi = xi^2 (6 - 4 xi + xi^2) / 3 overestimates w by 0.40%
    (sqrt(162/13) = 3.5301 vs 1.8751^2 = 3.5160), so 0.40% of any DEM-vs-SDOF period error
    is the SDOF's own. Tolerance 3% vs the SDOF (issue 5); measured +0.95% (vs EB +0.55%, of
    which Timoshenko's shear and rotary inertia explain about +0.3%).
    """
    from compare.runners.dem_continuum import continuum_system, first_frequency

    scene = load_scene("cantilever-gravity-linear")
    EI, m, _ = _cantilever_constants(scene)
    system, _, _, post = continuum_system(scene)
    p = system.particles
    w = first_frequency(post.stiffness, p.mass, p.inertia, p.fixed)
    T = 2 * math.pi / w
    T_sdof = 2 * math.pi / math.sqrt(162 / 13 * EI / (m * L ** 4))
    T_eb = 2 * math.pi / (BETA1 ** 2 * math.sqrt(EI / (m * L ** 4)))
    assert T_eb / T_sdof - 1 == pytest.approx(0.0040, abs=2e-4)   # the SDOF's own error
    assert abs(T / T_sdof - 1) < 0.03
    assert abs(T / T_eb - 1) < 0.03


@pytest.fixture(scope="module")
def sdof_run(tmp_path_factory, cli_module):
    out = tmp_path_factory.mktemp("sdof") / "run"
    r = cli_module("run", "cantilever-gravity-linear", "--method", "analytical", "--out", out,
                   "--set", "time.end=1.6")
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def cli_module():
    from conftest import femdem

    return femdem


def _dem_cantilever(cli, out, radius, dt):
    r = cli("run", "cantilever-gravity-linear", "--method", "dem", "--out", out, "--set", "time.end=1.6",
            "--set", f"dem.radius={radius}", "--set", f"dem.dt={dt}")
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.slow
def test_cantilever_dynamic_peak_and_period(tmp_path, cli_module, sdof_run):
    """cantilever-gravity-linear, sudden gravity (x 0.01), 1062 discs, dt 1e-4 s, to 1.6 s
    (one period): tip history of probe A against the SDOF (compare.analytical,
    `femdem compare --reference`): first peak -2 p*/k* = -17.94 mm at T/2 = 0.761 s.

    Tolerances (issue 5): period 3%, first peak 5%. How much of the difference is the
    SDOF's: its single Rayleigh mode gives a period 0.40% short of the exact EB first mode,
    and it misses the higher modes, which at the first peak add 1.27% to it (the exact EB
    modal series peaks at -2.025 x static = -18.17 mm, at 0.7516 s): so -1.27% of the
    peak error and ~ -1.3% of the peak time come from the SDOF. Measured: peak_rel -2.29%
    (DEM deeper; vs exact EB -1.0%, the lattice's static +0.9%), period_rel (from the first
    turning points) +0.63%.
    """
    run = _dem_cantilever(cli_module, tmp_path / "dem", 0.0144, 1e-4)
    cmp = tmp_path / "cmp"
    r = cli_module("compare", run, "--reference", sdof_run, "--out", cmp)
    assert r.returncode == 0, r.stderr
    n = _norms(cmp, "A", "uy")
    assert abs(n["period_rel"]) < 0.03, n
    assert abs(n["peak_rel"]) < 0.05, n
    meta = json.loads((run / "meta.json").read_text())
    assert meta["resolution"]["particles"] == 1062


@pytest.mark.slow
def test_cantilever_error_vs_R(tmp_path, cli_module):
    """cantilever-gravity-linear: how the lattice's error depends on R (issue 5 asks for
    "about first order" over R = 0.0288, 0.0144, 0.0072). That was NOT reproduced; what holds:

    Static tip deflection (exact solve K d = f of the run's own lattice, static_response)
    against Euler-Bernoulli m g L^4 / (8 E' I) = 8.970 mm, spacing fit (SPEC 5):
    measured R = 0.0288 (5 rows): +4.92%, 0.0144 (9): -0.58%, 0.0072 (18): -0.93%,
    0.0036 (37): +0.21%. Not monotone, no rate to fit. Why:
      - the 5-row lattice lumps the section into 5 rows, each owning dy: its second
        moment is sum dy y_k^2 = (1 - 1/n^2) H^3 / 12, so it bends 1 / (1 - 1/25) - 1 =
        +4.17% more; with beam theory's own +0.48% (Timoshenko shear, the continuum is
        softer than EB) that predicts +4.7%, measured +4.9%. This lumping is inherent to a
        lattice fitted to the body's area (SPEC 5's fit), not a kernel error (the kernel
        matches the assembled K to 1e-7). fit = "radius" measures +2.6% only because it
        shortens the beam 0.5% (L^4: -2.1%), which hides, not removes, the same +4.8%.
      - from 9 rows on, 1/n^2 (<= 1.2%) is of the size of the other O(1%) effects that do
        not shrink smoothly with R: the fit's distortion of each lattice (dy/(sqrt 3 R)
        = 1.02, 1.02, 0.996) corrected by calibrate_families, the clamp's two staggered
        rows, beam theory vs the plane-strain continuum (0.5%). The errors there are 1%
        and change sign.
    Dynamic first peak (sudden gravity, R = 0.0288 and 0.0144, to 1.6 s) against the
    exact EB modal series (-18.17 mm): measured +5.06% and -0.46%: it follows the static
    error (the dynamics adds < 1.5%: period and mode shape), so the 5% at 5 rows is the
    static lumping above.
    Asserted: the 5-row static error within 1% of the lumped-row prediction; every lattice
    of >= 9 rows within 1.5% static; the finest (37 rows) within 0.5%; each first-peak
    error within 1.5% of its lattice's static error. A FEM reference on the same body, and
    a lattice fitted to the bending stiffness, would be needed for a clean rate.
    """
    from compare.runners.dem_continuum import static_response

    scene = load_scene("cantilever-gravity-linear")
    EI, m, q = _cantilever_constants(scene)
    exact = q * L ** 4 / (8.0 * EI)
    static = {}
    for R in (0.0288, 0.0144, 0.0072, 0.0036):
        _, u, meta = static_response(scene.with_(dem__radius=R))
        static[R] = (-u[0, 1] / exact - 1.0, meta["resolution"]["packing"]["rows"])
    print("static tip errors vs EB (error, rows)", static)
    n5 = static[0.0288][1]
    assert n5 == 5
    mat = scene.material                 # Timoshenko shear term E' / (3 kappa G) (H / L)^2, kappa 5/6
    timoshenko = mat.plane_strain_modulus / (3.0 * (5.0 / 6.0) * mat.E / (2 * (1 + mat.nu))) * (H / L) ** 2
    predicted = (1.0 + timoshenko) / (1.0 - 1.0 / n5 ** 2) - 1.0
    assert abs(static[0.0288][0] - predicted) < 0.01, (static, predicted)
    assert all(abs(e) < 0.015 for R, (e, n) in static.items() if n >= 9), static
    assert abs(static[0.0036][0]) < 0.005, static
    t = np.arange(0.0, 1.6 + 1e-9, 0.005)
    _, peak_eb = first_peak(t, -euler_bernoulli_uniform_tip(t, EI, m, q))
    for R in (0.0288, 0.0144):
        run = _dem_cantilever(cli_module, tmp_path / f"r{R}", R, 1e-4)
        tt, uy = _probe(run, "A", "uy")
        _, peak = first_peak(tt, uy)
        err = peak / peak_eb - 1.0
        print(f"R {R}: first-peak error {err:+.4f}, static {static[R][0]:+.4f}")
        assert abs(err - static[R][0]) < 0.015, (R, err, static[R])


# notched beam: tests/test_notched_beam.py


# ----------------------------------------------------------------------------- plasticity
def _first_swing(run):
    """(first trough, the return after it, the second trough) of the mid-span sag uy (m)."""
    t, uy = _probe(run, "mid", "uy")
    i1 = int(np.argmin(np.where(t < 0.15, uy, np.inf)))                  # first trough, ~0.10 s
    j = i1 + int(np.argmax(uy[i1:][t[i1:] < t[i1] + 0.15]))              # the return, ~0.20 s
    i2 = j + int(np.argmin(uy[j:][t[j:] < t[j] + 0.15]))                 # second trough, ~0.30 s
    return float(uy[i1]), float(uy[j]), float(uy[i2])


@pytest.mark.slow
def test_clamped_beam_permanent_set(tmp_path, cli_module):
    """clamped-beam-j2 (thesis 5.6.3 case II: E 10 MPa, nu 0.25, 20 kN/m^3, yield 135 kPa,
    sudden gravity, to 0.5 s), shrunk to R = 0.02 m (dt 2e-4 s): mid-span sag for elastic
    DEM, the thesis's reduced-stiffness model and the permanent-set model (dem.plasticity).

    Reference: an elastic beam under sudden gravity swings between 0 and twice its static
    sag (the exact static solve on the same lattice, dem.lattice.solve_static: -12.50 mm):
    its first return comes back to ~0 and the mean of its turning points is the static sag.
    The sudden load's overshoot doubles the stress, so the beam yields at the clamps and at
    mid-span: a model with permanent set returns short of 0. Asserted: elastic return within
    5% of the first trough from 0 (higher modes ripple the record), elastic mean of turning
    points within 3% of the static sag; permanent-set return beyond 5% of the trough (a set);
    reduced-stiffness return within 5% (a secant model has no set: the thesis's criticism).
    Measured (mm): elastic trough -25.39, return +0.15, 2nd trough -25.20 (mean of turning
    points -12.57, static -12.50); reduced-stiffness -25.55, +0.07, -25.23 (period +4%);
    permanent-set -25.58, -2.87, -25.42 (a set of 2.9 mm, 11% of the trough).
    """
    from compare.runners.dem_continuum import static_response

    common = ["--set", "dem.radius=0.02", "--set", "dem.dt=2e-4"]
    swing = {}
    for model in ("none", "reduced-stiffness", "permanent-set"):
        run = tmp_path / model
        r = cli_module("run", "clamped-beam-j2", "--method", "dem", "--out", run, "--set",
                       f"dem.plasticity={model}", *common)
        assert r.returncode == 0, r.stderr
        swing[model] = _first_swing(run)
    scene = load_scene("clamped-beam-j2").with_(dem__radius=0.02, dem__plasticity="none")
    _, u, _ = static_response(scene)
    static = float(u[0, 1])
    print("swings (trough, return, trough)", swing, "static elastic", static)
    trough, ret, trough2 = swing["none"]
    assert abs(ret) < 0.05 * abs(trough)
    assert abs(0.5 * (ret + 0.5 * (trough + trough2)) / static - 1) < 0.03
    trough, ret, _ = swing["permanent-set"]
    assert ret < -0.05 * abs(trough)
    trough, ret, _ = swing["reduced-stiffness"]
    assert abs(ret) < 0.05 * abs(trough)


@pytest.mark.slow
def test_s_beam_permanent_set_survives_the_clamp_hinge(tmp_path, cli_module):
    """s-beam-j2 (thesis 5.6.4 case II, E 40 MPa, yield 135 kPa, sudden gravity), shrunk to
    0.5 s: the permanent-set model used to blow up at 0.27-0.32 s (exit 3). Diagnosis: the
    return map's eps_p is a Green-Lagrange strain, but the bond rest length was set to
    L0 (1 + e_nn) instead of the stretch L0 sqrt(1 + 2 e_nn); the linear form is longer by
    L0 e_nn^2 / 2 for either sign, so every yielding bond pushed its discs apart, the
    clamp triangles' strain grew, the return map added more eps_p (up to 1.05) until a
    triangle inverted (J = -0.5 at 0.275 s, measured). Fixed in dem.plasticity.
    Asserted: the run completes; the free end B sags more than the elastic beam's (the
    clamp yields: a hinge), and both sag (uy < 0).
    Open (reported): past ~0.8 s the fixed model still fails (energy +12% at 0.85 s; the
    clamp triangles keep losing area, J 0.76 at 0.5 s, which J2 cannot: the lattice's
    in-plane rest state ignores eps_p_zz); the reduced-stiffness model collapses at the
    clamp at 0.31 s (it scales the bulk stiffness with the yield factor, down to 0.003,
    and J -> 0): an inherent defect of the thesis's secant model, not fixed here.
    """
    sag = {}
    for model in ("none", "permanent-set"):
        run = tmp_path / model
        r = cli_module("run", "s-beam-j2", "--method", "dem", "--out", run, "--set", "time.end=0.5",
                       "--set", f"dem.plasticity={model}")
        assert r.returncode == 0, r.stderr
        t, uy = _probe(run, "B", "uy")
        sag[model] = float(uy[-1])
    print("s-beam B uy at 0.5 s", sag)
    assert sag["none"] < 0 and sag["permanent-set"] < sag["none"], sag

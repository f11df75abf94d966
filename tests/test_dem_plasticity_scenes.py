"""DEM plasticity on the thesis's S-beam (5.6.4 case II) against the FEM J2 reference.

The S-beam under sudden gravity cannot carry its own weight once the clamp yields: the
clamp section's plastic moment (perfect plasticity, yield 135 kPa, thickness 0.2 m) is
far below the gravity moment, so the beam forms a hinge there and folds over, the free
end B falling 4.39 m in 1 s (FEM). The DEM must follow a mechanism with plastic strains of
order 1 at the hinge; this is what broke both DEM models (dem.plasticity docstring).
"""
from __future__ import annotations

import csv

import numpy as np
import pytest

# FEM J2 reference: `femdem run s-beam-j2 --method fem` (finite-strain J2 Hencky, 60 Q2
# quadrilaterals h = 0.1, Newmark dt 1e-3; fem_ref), run 2026-12-13 on branch plastic:
# uy of probe B (m) at t = 0, 0.05, ..., 1.0 s.
FEM_B_UY = np.array([0.0000, -0.0123, -0.0494, -0.1131, -0.2112, -0.3156, -0.4281, -0.5596, -0.7082,
                     -0.8759, -1.0621, -1.2661, -1.4988, -1.7658, -2.0634, -2.3895, -2.7446, -3.1238,
                     -3.5204, -3.9409, -4.3884])
FEM_T = np.linspace(0.0, 1.0, 21)


@pytest.fixture(scope="module")
def cli_module():
    from conftest import femdem

    return femdem


def _probe(run, probe, q):
    rows = [r for r in csv.DictReader(open(run / "probes.csv")) if r["probe"] == probe]
    return np.array([float(r["t"]) for r in rows]), np.array([float(r[q]) for r in rows])


def _rel_l2_vs_fem(run):
    t, uy = _probe(run, "B", "uy")
    keep = FEM_T <= t[-1] + 1e-9
    a = np.interp(FEM_T[keep], t, uy)
    b = FEM_B_UY[keep]
    return float(np.linalg.norm(a - b) / np.linalg.norm(b)), float(uy[-1]), float(t[-1])


@pytest.mark.slow
@pytest.mark.parametrize("model", ["reduced-stiffness", "permanent-set"])
def test_s_beam_j2_follows_the_fem_collapse(tmp_path, cli_module, model):
    """s-beam-j2 (E 40 MPa, nu 0.25, 20 kN/m^3, yield 135 kPa, R 0.0133 m, 1732 discs,
    dt 5e-5 s) to its end time 1.0 s with each DEM plasticity model.

    Reference: FEM J2 history of B's uy above (fem_ref, h = 0.1 Q2), final -4.388 m.
    Measured (2026-12-13): reduced-stiffness rel L2 0.013 (final -4.470 m, +1.9%),
    permanent-set 0.012 (final -4.391 m, +0.1%). Before the fixes both failed with exit 3
    (reduced-stiffness at 0.31 s: the scaled bonds lost the bulk stiffness and the clamp
    triangles collapsed, J 0.27; permanent-set at 0.85 s).
    Tolerance: rel L2 < 0.05 and final uy within 5%. The fall is set by the hinge's
    moment capacity and the beam's mass (both represented to about 1-2%: the lattice fit
    of the 0.2 m thickness, 7-8 rows, and the secant/explicit return map of the models);
    the hinge localises over fewer rows in the lattice than over the coarse FEM mesh,
    which shifts B's horizontal path (ux rel L2 0.16-0.28, not asserted). Not asserted
    either: permanent-set's hinge triangles fold from ~0.75 s (42 of 3010 inverted at 1 s:
    its Green-strain return map is isochoric to first order only; docs/plasticity.md),
    while reduced-stiffness keeps J in 0.90-1.11. An elastic beam
    (B swinging by ~0.2 m) or a model that stops early fails this by an order of magnitude.
    """
    run = tmp_path / model
    # like with like: the FEM has no contact, and from ~0.9 s its folding arm passes through
    # the lower half-ring (the DEM without contact: unjoined discs 2 R into each other at
    # 0.99 s). So the DEM runs without self contact here; the default (contact on) is
    # checked below to stop that pass-through, which is where the two must part.
    r = cli_module("run", "s-beam-j2", "--method", "dem", "--out", run, "--set", f"dem.plasticity={model}",
                   "--set", "dem.self_contact=false")
    assert r.returncode == 0, r.stderr
    rel, final, t_end = _rel_l2_vs_fem(run)
    print(model, "rel L2 of B uy vs FEM", rel, "final", final)
    assert t_end == pytest.approx(1.0)
    assert rel < 0.05
    assert final == pytest.approx(FEM_B_UY[-1], rel=0.05)


@pytest.mark.slow
def test_s_beam_j2_folds_onto_itself_with_contact(tmp_path, cli_module):
    """The same collapse with the default self contact (dem.self_contact): the folding arm
    reaches the lower half-ring near 0.9 s and rests on it instead of passing through.
    Measured (2026-12-13, reduced-stiffness): without contact the smallest gap between
    unjoined discs is -1.99 R at 0.99 s (interpenetrated, as the contact-free FEM); with
    it -0.076 R (largest overlap at any step 0.14 R), and B ends at uy -4.97 m, ux -1.64 m
    (FEM, passing through: -4.39 m, -0.81 m). Asserted: the run is ok, the smallest gap
    stays above -0.5 R (the sweep's interpenetration bound: a disc inside a hexagonal lattice
    overlaps a neighbour by >= 0.85 R) and the histories agree with the contact-free
    reference before the contact (rel L2 < 0.05 up to 0.8 s)."""
    import json

    run = tmp_path / "contact"
    r = cli_module("run", "s-beam-j2", "--method", "dem", "--out", run)
    assert r.returncode == 0, r.stderr
    sc = json.loads((run / "meta.json").read_text())["self_contact"]
    print("self contact", sc)
    assert not sc["interpenetrated"] and sc["min_gap_R"] > -0.5, sc
    t, uy = _probe(run, "B", "uy")
    keep = FEM_T <= 0.8 + 1e-9
    a = np.interp(FEM_T[keep], t, uy)
    assert np.linalg.norm(a - FEM_B_UY[keep]) / np.linalg.norm(FEM_B_UY[keep]) < 0.05


@pytest.mark.slow
def test_s_beam_j2_literal_thesis_model_fails_cleanly(tmp_path, cli_module):
    """The thesis's model as written (5.13-5.14: bond kn x the mean node factor, nothing
    else; dem.plasticity = "reduced-stiffness-thesis") cannot carry the S-beam's hinge:
    the factor at the clamp falls to 0.002 by 0.3 s and with it the bulk stiffness, the
    clamp triangles lose volume (J 0.27 at 0.30 s, measured; J2 keeps J ~ 1) and a disc is
    thrown out. Asserted: exit 3 before 0.5 s with a one-line error naming the failure and
    the time (measured: a disc left the domain at t = 0.375 s), and up to then B follows
    the FEM fall (rel L2 < 0.1; measured 0.033 to 0.35 s)."""
    run = tmp_path / "thesis"
    r = cli_module("run", "s-beam-j2", "--method", "dem", "--out", run, "--set", "time.end=0.5",
                   "--set", "dem.plasticity=reduced-stiffness-thesis")
    assert r.returncode == 3, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "t=" in err[0], r.stderr
    rel, _, t_end = _rel_l2_vs_fem(run)
    assert 0.2 < t_end < 0.5
    assert rel < 0.1

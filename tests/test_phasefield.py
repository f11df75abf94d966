"""Phase-field fracture (fem_ref.phasefield) on the single-edge-notched specimens of Miehe,
Hofacker & Welschinger (2010, Int. J. Numer. Meth. Engng 83:1273): a 1 mm square, a notch
from the left edge to the centre, E 210 GPa, nu 0.3, Gc 2.7 N/mm. The tests run shrunk
versions (l = 0.08 mm instead of 0.015, h = l/2 in the band, fewer load steps) through the
CLI; docs/phase-field.md gives the full runs. Numbers in docstrings were measured on this
machine (dolfinx 0.5.2, serial).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fem_ref.phasefield import effective_toughness_factor, length_from_strength

GC = 2700.0
COARSE_L = 8e-5


def _homogeneous_peak(model, E=1.0, Gc=1.0, l=1.0):
    """Largest stress of the homogeneous 1D bar: for each strain, d minimises
    E/2 (1-d)^2 eps^2 + Gc/(4 c_w) w(d)/l over [0, 1] (brute force on a fine d grid)."""
    d = np.linspace(0.0, 1.0, 20001)
    cw, w = (2 / 3, d) if model == "AT1" else (0.5, d ** 2)
    best = 0.0
    for eps in np.linspace(1e-3, 3.0, 3000) * math.sqrt(Gc / (E * l)):
        energy = 0.5 * E * (1 - d) ** 2 * eps ** 2 + Gc / (4 * cw) * w / l
        k = int(np.argmin(energy))
        best = max(best, E * (1 - d[k]) ** 2 * eps)
    return best


@pytest.mark.parametrize("model", ["AT1", "AT2"])
def test_length_from_strength_gives_the_homogeneous_peak_stress(model):
    """length_from_strength(model, E, Gc, sigma_c) must make the homogeneous bar's peak
    stress sigma_c (Pham et al. 2011; Tanne et al. 2018: AT1 l = 3 E Gc / (8 sigma_c^2),
    AT2 l = 27 E Gc / (256 sigma_c^2)). Checked by minimising the 1D energy over d on a
    grid of 20001 values (brute force, independent of the closed forms): within 0.2%
    (the grid's resolution of the peak)."""
    E, Gc, sc = 2.0, 3.0, 0.7
    l = length_from_strength(model, E, Gc, sc)
    assert _homogeneous_peak(model, E, Gc, l) == pytest.approx(sc, rel=2e-3)


def _run(cli, scene, out, *sets):
    r = cli("run", scene, "--method", "fem", "--out", out, *[a for s in sets for a in ("--set", s)], timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads((out / "meta.json").read_text())


@pytest.mark.fem
@pytest.mark.slow
def test_sen_tension_crack_runs_straight_and_dissipates_gc(tmp_path, cli):
    """SEN tension (Miehe et al. 2010 fig. 7): the crack runs straight from the notch to the
    right edge. Shrunk: AT1, Amor split, l = 0.08 mm, h = 0.04 mm, 35 steps of 0.2 um.
    Asserted: every vertex of the path within h (= l/2) of the notch's line y = L/2 (the
    published straight path; measured 0.5 h: the ridge of a Delaunay mesh zigzags by about
    that; the kink over h .. 0.1 mm, -4.7 deg, is that zigzag and is not asserted); the end on
    the right face within 2 h; surface energy / (Gc x path length x Gc_eff/Gc) within 5% of 1
    (Gc_eff = Gc (1 + 3h/(8l)) for AT1, Bourdin et al. 2008 / Tanne et al. 2018; measured
    1.041 with the 2.5 um notch; 1.026 with the earlier 10 um one)."""
    from compare import cracks

    meta = _run(cli, "sen-tension", tmp_path / "t", f"fem.phase_field_length={COARSE_L}", "fem.steps=35")
    f = meta["fracture"]
    c = f["crack"]
    print(json.dumps(f, indent=1))
    path = cracks.read_cracks(tmp_path / "t" / "fields" / "cracks.csv")
    assert np.max(np.abs(path["y"] - 0.5e-3)) <= f["h_band"]
    assert c["end_face"] == "right" and c["end_face_gap"] <= 2 * f["h_band"]
    ratio = f["surface_energy"] / (GC * c["length"] * f["gc_eff_factor"])
    print("energy ratio", ratio)
    assert abs(ratio - 1.0) < 0.05


@pytest.mark.fem
@pytest.mark.slow
def test_sen_shear_crack_kinks_down_and_dissipates_gc(tmp_path, cli):
    """SEN shear (Miehe et al. 2010 fig. 9; top moved right, u_y = 0 on the top, left and
    right edges): the crack leaves the notch downward and curves to the bottom face near
    the right corner. The specimen loads the notch in pure mode II. Reference kink: -75.2 deg,
    the direction of maximum energy release rate of a kinked mode-II crack (Hussain, Pu &
    Underwood 1974); local symmetry gives -77.3 deg and the maximum hoop stress -70.5 deg.
    Shrunk: AT1, spectral split, l = 0.08 mm, 40 steps of 0.4 um, the default 2.5 um notch.
    The kink is the least-squares direction over h .. 0.1 mm from the tip. Measured here
    -73.3 deg. The full runs (docs/phase-field.md) give -76.2 deg at l = 0.015 mm (-74.6 with
    a 1.25 um notch) and -72.0 at 0.01 mm. Asserted: within 5 deg of -75.2; a crack that
    left the root flatter, as from a blunt 10 um notch (-64.2 deg here), fails. The end is on
    the bottom face (within 2 h), right of x = 0.8 mm. Surface energy / (Gc x path length x
    Gc_eff/Gc) within 5% of 1 (measured 0.970)."""
    meta = _run(cli, "sen-shear", tmp_path / "s", f"fem.phase_field_length={COARSE_L}", "fem.steps=40")
    f = meta["fracture"]
    c = f["crack"]
    print(json.dumps(f, indent=1))
    assert c["kink_angle_deg"] == pytest.approx(-75.2, abs=5.0)
    # on the bottom face (it reaches the bottom right corner, where the nearest-face label is a tie)
    assert c["end"][1] <= 2 * f["h_band"] and c["end"][0] > 0.8e-3
    ratio = f["surface_energy"] / (GC * c["length"] * f["gc_eff_factor"])
    print("energy ratio", ratio)
    assert abs(ratio - 1.0) < 0.05


@pytest.mark.fem
@pytest.mark.slow
def test_a_step_that_does_not_converge_is_bisected_and_its_work_booked(tmp_path, cli):
    """fem.phase_field_max_cuts: a load step whose alternate minimisation reaches
    fem.phase_field_max_sweeps is undone and done again in two halves. The shrunk SEN shear
    of the test above with the cap at 60 sweeps (the plain run's largest step takes 287):
    the crack-forming steps are cut (measured: 2 cuts). Asserted: at least one cut, the log
    names the substeps; the external work summed over the substeps still closes the energy
    balance as the plain run does ((W - E_el - Gamma) / W = 0.028 there, 0.048 with the cuts;
    within 0.1 here: a substep's work dropped or booked twice would move it by 10% or more,
    as the cut steps carry most of the dissipation); the path and the dissipated energy as in
    the test above."""
    out = tmp_path / "s"
    meta = _run(cli, "sen-shear", out, f"fem.phase_field_length={COARSE_L}", "fem.steps=40",
                "fem.phase_field_max_sweeps=60", "fem.phase_field_max_cuts=1")
    f = meta["fracture"]
    print(json.dumps({k: v for k, v in f.items() if k != "crack"}, indent=1))
    assert f["cuts"] >= 1 and f["max_cuts"] == 1 and f["max_sweeps"] == 60
    assert " in 2 substeps" in (out / "phase_field.log").read_text()
    assert abs(f["energy_balance_rel"]) < 0.1
    c = f["crack"]
    assert c["kink_angle_deg"] == pytest.approx(-75.2, abs=5.0)
    ratio = f["surface_energy"] / (GC * c["length"] * f["gc_eff_factor"])
    assert abs(ratio - 1.0) < 0.05


@pytest.mark.fem
@pytest.mark.parametrize("sets, key", [
    (("fem.phase_field_length=1e-5", "geometry.parameters.h_fine=2e-5"), "fem.phase_field_length"),
    (("fem.phase_field_split=spectral",), "fem.phase_field_split"),
    (("fem.phase_field_model=AT1", "fem.phase_field_irreversibility=history"), "fem.phase_field_irreversibility"),
    (("fem.phase_field_max_cuts=11",), "fem.phase_field_max_cuts"),
    (("fem.phase_field_max_sweeps=1",), "fem.phase_field_max_sweeps"),
])
def test_bad_phase_field_input_exits_2_naming_the_key(tmp_path, cli, sets, key):
    """A length scale the band's elements cannot resolve (h > l/2), a split the model lacks,
    AT1 with a history field: exit 2, one line `error: ...` naming the key, no traceback."""
    r = cli("run", "sen-tension", "--method", "fem", "--out", tmp_path / "bad", "--set", "fem.steps=1",
            *[a for s in sets for a in ("--set", s)])
    assert r.returncode == 2, (r.returncode, r.stderr[-1500:])
    assert key in r.stderr and "Traceback" not in r.stderr


def test_effective_toughness_factor():
    """Bourdin, Francfort & Marigo (2008): AT2 Gc_eff/Gc = 1 + h/(2l); AT1 1 + 3h/(8l)."""
    assert effective_toughness_factor("AT2", 0.5, 1.0) == pytest.approx(1.25)
    assert effective_toughness_factor("AT1", 0.5, 1.0) == pytest.approx(1.1875)


def test_polyline_follows_a_band_of_points_and_paths_compare_by_distance():
    """compare.cracks on synthetic points: a band 3 rows wide (0.5 mm spacing, jittered by
    0.1 mm) along a straight line leaving the tip at -60 deg, and the path offset by 2 mm.
    The polyline must start at the tip, follow
    the line within one spacing, end within 3 spacings of the band's far end; the kink is -60 deg within 1 deg;
    the mean distance between the path and its 2 mm offset copy is 2 mm within 5%."""
    from compare import cracks

    rng = np.random.default_rng(3)
    tip = np.array([0.0, 0.0])
    u = np.array([math.cos(math.radians(-60)), math.sin(math.radians(-60))])
    n = np.array([-u[1], u[0]])
    s = np.arange(0.0005, 0.05, 0.0005)
    pts = np.vstack([np.outer(s, u) + k * 0.0005 * n for k in (-1, 0, 1)])
    pts += rng.normal(scale=1e-4, size=pts.shape)
    line = cracks.polyline(pts, tip, link=0.0015)
    assert np.allclose(line[0], tip)
    off = np.abs((line - tip) @ n)
    assert off[:-1].max() < 0.0005, off.max()  # the end is the band's farthest point, kept as it is
    assert np.hypot(*(line[-1] - 0.05 * u)) < 0.0015
    k = cracks.kink_angle(line, tip, np.array([1.0, 0.0]), (0.001, 0.02))
    assert k == pytest.approx(-60.0, abs=1.0)
    shifted = line + 0.002 * n
    c = cracks.compare_paths(line, shifted, 0.0005)
    assert c["mean_distance"] == pytest.approx(0.002, rel=0.05)


def test_compare_runs_and_report_section_on_synthetic_run_directories(tmp_path):
    """compare.cracks.compare_runs / report_section on two hand-made run directories: a DEM
    run whose broken bonds lie on the line from the notch tip (0.22, 0.08) to (0.25, 0.0),
    and an FEM polyline 1 mm to the right of it. Mean path distance 1 mm (the offset, within
    10%: the ends differ by the offset's projection), peak-load ratio 60/72, both ends on the
    bottom face; the section names both and writes its figure."""
    from types import SimpleNamespace

    from compare import cracks

    tip, end = np.array([0.22, 0.08]), np.array([0.25, 0.0])
    s = np.linspace(0.0, 1.0, 60)[1:]
    pts = tip + np.outer(s, end - tip)
    u = (end - tip) / np.linalg.norm(end - tip)
    n = np.array([u[1], -u[0]])
    crack = {"notch_tip": tip.tolist(), "notch_axis": [0.0, -1.0], "ligament": 0.08, "radius": 0.001,
             "bbox": [0.0, 0.0, 0.44, 0.1]}
    runs = []
    for method, xy, extra in (("dem", pts, {}), ("fem", np.vstack([tip, pts + 0.001 * n]), {"h_band": 0.0008})):
        d = tmp_path / method
        (d / "fields").mkdir(parents=True)
        (d / "fields" / "cracks.csv").write_text("t,x,y,cause,bond\n" + "".join(
            f"{i * 0.01},{x},{y},tension,{i}\n" for i, (x, y) in enumerate(xy)))
        (d / "load_curve.csv").write_text("t,force,control,lever\n0,0,0,0\n1,%g,5e-6,2e-5\n" % (72 if method == "dem" else 60))
        meta = {"method": method, "status": "ok", "fracture": {"crack": crack, **extra},
                "load_curve": {"peak_force": 72.0 if method == "dem" else 60.0}}
        runs.append(SimpleNamespace(path=d, meta=meta))
    c = cracks.compare_runs(runs[0].path, runs[0].meta, runs[1].path, runs[1].meta)
    assert c["mean_distance"] == pytest.approx(0.001, rel=0.1)
    assert c["peak_ratio_fem_over_dem"] == pytest.approx(60 / 72)
    assert c["dem"]["end_face"] == c["fem"]["end_face"] == "bottom"
    md, body = [], []
    (tmp_path / "figs").mkdir()
    cracks.report_section("nb", runs, tmp_path / "figs", md, body)
    text = "\n".join(md)
    assert f"Path distance: mean {c['mean_distance'] * 1e3:.2f} mm" in text and "peak load FEM/DEM 0.833" in text
    assert (tmp_path / "figs" / "nb-cracks.png").is_file()
    html = "".join(body)  # the HTML report: a real table and paragraphs, not the markdown source
    assert "<th>DEM</th><th>FEM</th>" in html and "<td>kink at the notch</td>" in html and "|---" not in html
    assert "<p>Path distance: mean" in html and html.count("<img") == 1


@pytest.mark.fem
@pytest.mark.slow
def test_sen_tension_at2_history_field_runs_straight(tmp_path, cli):
    """AT2 with Miehe's history field and spectral split (the model of Miehe et al. 2010) on
    the shrunk SEN tension specimen (l = 0.08 mm, 35 steps): the crack runs straight to
    the right edge (every vertex within h of y = L/2, end within 2 h of the right face).
    The energy is only printed: AT2 damages the whole strained body a little before the
    crack forms (no elastic phase), so Gamma / (Gc a Gc_eff/Gc) is above 1 (measured 1.19);
    the AT1 tests check the dissipation."""
    from compare import cracks

    meta = _run(cli, "sen-tension", tmp_path / "t", f"fem.phase_field_length={COARSE_L}", "fem.steps=35",
                "fem.phase_field_model=AT2", "fem.phase_field_split=miehe")
    f = meta["fracture"]
    assert f["irreversibility"] == "history" and f["model"] == "AT2"
    path = cracks.read_cracks(tmp_path / "t" / "fields" / "cracks.csv")
    assert np.max(np.abs(path["y"] - 0.5e-3)) <= f["h_band"]
    c = f["crack"]
    assert 1e-3 - c["end"][0] <= 2 * f["h_band"]
    print("AT2 energy ratio", f["surface_energy"] / (GC * c["length"] * f["gc_eff_factor"]))

"""`--method fem` with `fem.fracture = "phase-field"`: a Scene -> fem_ref.phasefield -> run directory.

Material: E, nu, Gc = material.fracture_energy; the length scale is fem.phase_field_length,
or from material.tensile_strength (fem_ref.phasefield.length_from_strength: AT1
l = 3 E Gc / (8 f_t^2), AT2 l = 27 E Gc / (256 f_t^2)). The .geo's crack band is meshed at
h_fine = l / 2 (its `h_fine` parameter; a scene that sets a coarser h_fine, or a .geo
without one meshed coarser than l / 2, is bad input naming fem.phase_field_length).

Load control:
- `fem.displacements`: Dirichlet values growing linearly to `value` at time.end, in
  fem.steps equal steps (the SEN specimens); the load is the reaction on the first
  displaced group, in the displaced direction;
- `[loads.lever]` with `control` points: the DEM scene's loading beam, here quasi-static:
  the lever force F is spread 10:1 (the weights) as uniform tractions on the platens and
  found at each step so that the control variable (the CMSD) equals the servo's target
  c_p(t_n) (the limit of an infinitely stiff servo; no machine spring, no lag). The
  load-point displacement is the lever's, sum w_g x mean drop of group g.
`dem.elastic_platens` / `dem.elastic_supports` apply too, widened to at least 3 l: cells that
near the loading platens and supports get no damage driving force (as the DEM's bonds there
do not break).

Outputs: probes.csv (the scene's probes plus `load`: F against the CMSD and the load-point
displacement, columns `force`, `control`, `load_point`), energy.csv (elastic, external work,
dissipated = surface energy), load_curve.csv (as the DEM's), fields/phase_field.xdmf
(u and d), fields/cracks.csv (the crack polyline, compare.cracks), meta.json (fracture).
"""
from __future__ import annotations

import re
import time as _time
from pathlib import Path

import numpy as np

from ..errors import InputError, NumericalError
from ..rundir import RunWriter
from ..scene import Scene


# elastic zones are at least this many l wide: the edge singularity of a rigid support or
# a uniform platen traction damages a region a few l across (measured on the notched beam,
# l = 8 mm: two damage blobs ~3 l wide at the supports, which cut the beam at once)
ZONE_L = 3.0


def _length(scene: Scene, pf):
    m, f = scene.material, scene.fem
    if not (m.fracture_energy and m.fracture_energy > 0):
        raise InputError("material.fracture_energy: a phase-field run needs Gc > 0")
    if f.phase_field_length is not None:
        return float(f.phase_field_length), "fem.phase_field_length"
    if not (m.tensile_strength and m.tensile_strength > 0):
        raise InputError("fem.phase_field_length: give it, or material.tensile_strength to derive it from")
    return pf.length_from_strength(f.phase_field_model, m.E, m.fracture_energy, m.tensile_strength), \
        f"from material.tensile_strength ({f.phase_field_model})"


def _mesh_parameters(scene: Scene, l: float):
    """(.geo parameters, band element size): h_fine = l / 2 unless the scene sets it."""
    params = dict(scene.geometry.parameters)
    text = Path(scene.geometry.file).read_text()
    if re.search(r"\bh_fine\b", text):
        h = float(params.get("h_fine", 0.5 * l))
        if h > 0.5 * l * (1 + 1e-9):
            raise InputError(f"fem.phase_field_length: l = {l:g} m is below 2 x geometry.parameters.h_fine "
                             f"= {2 * h:g} m (the crack band must resolve l: h <= l/2)")
        params["h_fine"] = h
        return params, None, h
    h = float(scene.fem.mesh_size)
    if h > 0.5 * l * (1 + 1e-9):
        raise InputError(f"fem.phase_field_length: l = {l:g} m is below 2 x fem.mesh_size = {2 * h:g} m "
                         f"(h <= l/2 is needed)")
    return params, h, h


def _notch(scene):
    from .dem_continuum import _notch as notch
    return notch(scene)


def run(scene: Scene, out, progress=None):
    from .. import cracks, geometry
    from .fem import _piston

    try:
        import fem_ref.phasefield as pf
    except ImportError as exc:
        raise InputError(f"--method fem needs dolfinx ({exc}); run `make setup`") from None
    f, m = scene.fem, scene.material
    if f.scheme != "static":
        raise InputError("fem.scheme: a phase-field run is quasi-static; set fem.scheme = \"static\"")
    if f.degree != 1:
        raise InputError("fem.degree: the phase-field solver uses P1 elements; set fem.degree = 1")
    if f.cell != "triangle":
        raise InputError("fem.cell: the phase-field solver meshes triangles; set fem.cell = \"triangle\"")
    lv = scene.loads.lever
    if lv is None and not f.displacements:
        raise InputError("fem.displacements: a phase-field run needs displacement control or a [loads.lever] with control")
    if lv is not None and any(c.at is None for c in lv.control):
        raise InputError("loads.lever.control: --method fem takes control terms as points (`at`), not groups")
    l, l_source = _length(scene, pf)
    irr = f.phase_field_irreversibility or ("bounds" if f.phase_field_model == "AT1" else "history")
    params, size, h_band = _mesh_parameters(scene, l)
    t0, c0 = _time.perf_counter(), _time.process_time()
    times = scene.time.end * np.arange(1, f.steps + 1) / f.steps
    comp = {"x": 0, "y": 1}
    meta = {"scene": scene.name, "method": "fem", "resolved_scene": scene.to_dict(),
            "resolution": {"mesh_size": h_band, "degree": 1, "cell": "triangle"},
            "dt": scene.time.end / f.steps}
    with RunWriter(out, meta) as w:
        msh = w.fields_dir / "mesh.msh"
        data = geometry.mesh_geo(scene.geometry.file, params, size=size, order=1, msh_path=msh)
        t_mesh = _time.perf_counter() - t0
        groups = dict(data.groups)
        dirichlet = []
        for s in scene.supports:
            for c in s.fix:
                if c in comp:
                    dirichlet.append(pf.Dirichlet(s.group, comp[c]))
        for pd in f.displacements:
            dirichlet.append(pf.Dirichlet(pd.group, comp[pd.component], rate=pd.value))
        tractions, control, zones = (), (), []
        if lv is not None:
            tractions = tuple(zip(lv.groups, lv.weights))
            # the control variable: sum weight x downward displacement = sum (-weight) u_y
            control = tuple(pf.ControlPoint(c.at[0], c.at[1], 1, -c.weight) for c in lv.control)
            targets = tuple(float(_piston(t, lv.rate, lv.ramp)) for t in times)
            if scene.dem.elastic_platens > 0:
                zones += [(g, max(scene.dem.elastic_platens, ZONE_L * l)) for g in lv.groups]
        else:
            targets = tuple(float(t / scene.time.end) for t in times)
        if scene.dem.elastic_supports > 0:
            zones += [(s.group, max(scene.dem.elastic_supports, ZONE_L * l)) for s in scene.supports]
        reaction = f.displacements[0] if f.displacements else None
        cb = (lambda n, total: progress(times[n - 1])) if progress else None
        try:
            problem = pf.PhaseFieldProblem(
                mesh_file=str(msh), groups=groups, E=m.E, nu=m.nu, Gc=m.fracture_energy, length=l,
                targets=targets, model=f.phase_field_model, split=f.phase_field_split, irreversibility=irr,
                dirichlet=tuple(dirichlet), tractions=tractions, control=control,
                reaction_group=reaction.group if reaction else None,
                reaction_component=comp[reaction.component] if reaction else 1,
                elastic_zones=tuple(zones), tol=f.phase_field_tol,
                max_sweeps=f.phase_field_max_sweeps, max_cuts=f.phase_field_max_cuts,
                probes=tuple(pf.Probe(p.name, p.at[0], p.at[1]) for p in scene.probes if p.at),
                fields_dir=str(w.fields_dir), field_every=max(1, f.steps // 10), h_band=h_band)
            with open(w.tmp / "phase_field.log", "w") as logfile:  # one line per load step
                res = pf.solve(problem, progress=cb, log=lambda line: (logfile.write(line + "\n"), logfile.flush()))
        except pf.FemInputError as exc:
            raise InputError(str(exc)) from None
        except pf.FemDivergenceError as exc:
            w.fail(str(exc))
            w.meta["timing"] = {"setup": 0.0, "solve": _time.perf_counter() - t0, "output": 0.0}
            w.commit()
            raise NumericalError(str(exc)) from None
        t1 = _time.perf_counter()
        _write(w, scene, res, times, problem, l, l_source, irr, h_band, cracks)
        w.meta["timing"] = {"setup": res.timings["setup"] + t_mesh,
                            "solve": res.timings["solve"], "output": _time.perf_counter() - t1,
                            "cpu": _time.process_time() - c0}
    return w.out


def _write(w, scene, res, times, problem, l, l_source, irr, h_band, cracks):
    from scipy.spatial import cKDTree

    if scene.fem.displacements:  # the load parameter runs 0..1: the displacement is value x it
        scale = scene.fem.displacements[0].value
        res.control, res.load_point = res.control * scale, res.load_point * scale
        res.external_work = res.external_work * scale

    T = len(times)
    names = list(res.probes)
    cols = {"t": [], "probe": [], "x": [], "y": [], "ux": [], "uy": [], "sxx": [], "syy": [], "sxy": [],
            "force": [], "control": [], "load_point": []}
    for n in range(T):
        for name in names + ["load"]:
            pr = res.probes.get(name)
            cols["t"].append(times[n])
            cols["probe"].append(name)
            cols["x"].append(pr["x"] if pr else np.nan)
            cols["y"].append(pr["y"] if pr else np.nan)
            cols["ux"].append(pr["ux"][n] if pr else np.nan)
            cols["uy"].append(pr["uy"][n] if pr else np.nan)
            for q in ("sxx", "syy", "sxy"):
                cols[q].append(np.nan)
            cols["force"].append(res.force[n])
            cols["control"].append(res.control[n])
            cols["load_point"].append(res.load_point[n])
    w.write_probes({k: (v if k == "probe" else np.asarray(v, float)) for k, v in cols.items()},
                   extra=("force", "control", "load_point"))
    z = np.zeros(T)
    w.write_energy({"t": np.asarray(times), "kinetic": z, "elastic": res.elastic, "potential": z,
                    "external_work": res.external_work, "dissipated": res.surface})
    c = ("t", "force", "control", "lever")
    w.write_file("load_curve.csv", ",".join(c) + "\n0.0,0.0,0.0,0.0\n" + "".join(
        ",".join(repr(float(v)) for v in (times[n], res.force[n], res.control[n], res.load_point[n])) + "\n" for n in range(T)))
    k = int(np.argmax(res.force))
    # the crack polyline from the ridge nodes
    notch = _notch(scene)
    xy = np.column_stack([res.ridge["x"], res.ridge["y"]])
    link = 2.5 * h_band
    info = {"model": problem.model, "split": problem.split, "irreversibility": irr, "length": l,
            "length_source": l_source, "h_band": h_band, "h_ridge_mean_edge": res.h_ridge,
            "ridge_nodes": int(len(xy)), "sweeps_max": int(res.sweeps.max()), "sweeps_total": int(res.sweeps.sum()),
            "unconverged_steps": int(res.unconverged_steps), "notes": res.notes, "tol": problem.tol,
            "max_sweeps": problem.max_sweeps, "max_cuts": problem.max_cuts,
            "cuts": int(res.cuts),
            "surface_energy": float(res.surface[-1]),
            # external work = elastic + surface energy in a quasi-static run, up to what the
            # unstable steps lose (crack jumps release energy the sweeps do not book)
            "energy_balance_rel": float((res.external_work[-1] - res.elastic[-1] - res.surface[-1])
                                        / res.external_work[-1]) if res.external_work[-1] else None,
            "gc_eff_factor": __import__("fem_ref.phasefield", fromlist=["x"]).effective_toughness_factor(
                problem.model, h_band, l)}
    lines = ["t,x,y,cause,bond\n"]
    if notch is not None and len(xy):
        tip, axis, bbox = notch
        line = cracks.polyline(xy, tip, link)
        steps = np.asarray(res.ridge["step"])
        idx = cKDTree(xy).query_ball_point(line, link)
        vstep = np.array([steps[i].min() if len(i) else T - 1 for i in idx])
        vstep[0] = 0
        vstep = np.maximum.accumulate(vstep)
        ligament = _ligament(tip, axis, bbox)
        info["crack"] = cracks.path_metrics(line, tip, axis, bbox, near=(h_band, 0.2 * ligament))
        info["crack"]["notch_tip"] = [float(v) for v in tip]
        info["crack"]["notch_axis"] = [float(v) for v in axis]
        info["crack"]["ligament"] = ligament
        info["crack"]["bbox"] = [float(v) for v in bbox]
        info["crack"]["start"] = [float(v) for v in line[min(1, len(line) - 1)]]
        e = cracks.energy_per_length(res.surface, vstep, line, problem.Gc)
        info["energy_per_length"] = e
        for i, p in enumerate(line):
            lines.append(f"{float(times[vstep[i]])!r},{float(p[0])!r},{float(p[1])!r},phase-field,{i}\n")
    w.write_file("fields/cracks.csv", "".join(lines))
    # the final phase field on its mesh, for plots without an XDMF reader
    np.savez_compressed(w.fields_dir / "phase_field_final.npz", xyd=res.d_nodes, triangles=res.triangles)
    # the ridge nodes the polyline was made from (first step at d >= 0.9), to redo it
    w.write_file("fields/ridge.csv", "t,x,y\n" + "".join(
        f"{float(times[s_])!r},{float(x_)!r},{float(y_)!r}\n" for s_, x_, y_ in zip(res.ridge["step"], xy[:, 0], xy[:, 1])))
    w.meta["fracture"] = info
    w.meta["load_curve"] = {"file": "load_curve.csv", "peak_force": float(res.force[k]), "peak_time": float(times[k]),
                            "peak_control": float(res.control[k]), "peak_lever": float(res.load_point[k]),
                            "work": float(res.external_work[-1])}
    w.meta["resolution"].update(dofs=int(res.num_dofs), cells=int(res.num_cells))
    w.meta["steps"] = int(T)
    w.meta["fem"] = {"versions": res.versions, "field_files": [str(p) for p in res.field_files],
                     "wall": res.timings["wall"], "cpu": res.timings["cpu"]}


def _ligament(tip, axis, bbox):
    x0, y0, x1, y1 = bbox
    steps = []
    for k, (lo, hi) in enumerate(((x0, x1), (y0, y1))):
        if axis[k] != 0:
            steps.append(((hi if axis[k] > 0 else lo) - tip[k]) / axis[k])
    return float(min(steps))

"""Crack paths as polylines, and the comparison of two of them (DEM against the phase-field FEM).

Both methods write ``fields/cracks.csv`` with columns ``t,x,y,cause,bond``: the DEM one row
per broken bond (its midpoint, in breaking order), the phase-field FEM one row per vertex of
its crack polyline (the ridge d >= 0.9, ordered from the notch; ``t`` is the load step's
time at which the vertex first reached the ridge value, ``cause`` = ``phase-field``, ``bond``
the vertex index). ``polyline`` turns either point set into one ordered path from the notch
tip, by the same rule, so the two are compared like for like:

1. the points within ``link`` of each other form clusters; the main crack is the cluster
   holding the point nearest the notch tip;
2. its minimum spanning tree, and in it the path from the point nearest the tip to the
   point farthest from the tip (the crack's spine; side branches are dropped);
3. each vertex of that path is replaced by the mean of the cluster's points within
   ``link`` of it (the ridge of a band of points several spacings wide; the last vertex is
   kept as it is), and the result is resampled at ``link`` / 2 spacing from the notch tip.

``compare_paths`` gives the mean and the largest distance between the polylines (each
resampled uniformly, distances taken both ways), their kink angles at the notch, end
points and lengths. ``report_section`` is the report's "crack paths" section.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np


def read_cracks(path) -> dict:
    """cracks.csv -> {"t","x","y"} arrays (empty arrays for a file with a header only)."""
    t, x, y = [], [], []
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            t.append(float(row["t"]))
            x.append(float(row["x"]))
            y.append(float(row["y"]))
    return {"t": np.asarray(t), "x": np.asarray(x), "y": np.asarray(y)}


def polyline(xy, tip, link: float) -> np.ndarray:
    """Ordered (K, 2) crack path from ``tip`` through the main cluster of the points ``xy``
    (see the module docstring); the first vertex is ``tip``."""
    from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
    from scipy.spatial import cKDTree

    xy = np.asarray(xy, float).reshape(-1, 2)
    tip = np.asarray(tip, float)
    if len(xy) == 0:
        return tip.reshape(1, 2)
    tree = cKDTree(xy)
    G = tree.sparse_distance_matrix(tree, link).tocsr()
    ncomp, lab = connected_components(G, directed=False)
    start = int(np.argmin(np.hypot(*(xy - tip).T)))
    keep = np.flatnonzero(lab == lab[start])
    pts = xy[keep]
    if len(pts) < 2:
        return np.vstack([tip, pts])
    sub = cKDTree(pts)
    Gs = sub.sparse_distance_matrix(sub, link).tocsr()
    Gs.data = np.maximum(Gs.data, 1e-300)  # coincident points keep their edge
    mst = minimum_spanning_tree(Gs)
    mst = mst + mst.T
    s0 = int(np.argmin(np.hypot(*(pts - tip).T)))
    order, pred = breadth_first_order(mst, s0, directed=False, return_predecessors=True)
    # the end: the cluster's point farthest from the tip (as the DEM's crack metrics);
    # the spine: the tree's path to it
    far = int(np.argmax(np.hypot(*(pts - tip).T)))
    path = [far]
    while path[-1] != s0:
        path.append(int(pred[path[-1]]))
    spine = pts[path[::-1]]
    smooth = np.array([pts[sub.query_ball_point(p, link)].mean(axis=0) for p in spine])
    smooth[-1] = spine[-1]  # the end stays the crack's farthest point (a mean would pull it back)
    return resample(np.vstack([tip, smooth]), 0.5 * link)


def resample(line, step: float) -> np.ndarray:
    """The polyline at (about) uniform arclength spacing ``step``, ends kept."""
    line = np.asarray(line, float)
    if len(line) < 2:
        return line
    seg = np.hypot(*np.diff(line, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(math.ceil(s[-1] / step)), 1)
    si = np.linspace(0.0, s[-1], n + 1)
    return np.column_stack([np.interp(si, s, line[:, 0]), np.interp(si, s, line[:, 1])])


def length(line) -> float:
    line = np.asarray(line, float)
    return float(np.sum(np.hypot(*np.diff(line, axis=0).T))) if len(line) > 1 else 0.0


def point_to_polyline(p, line) -> np.ndarray:
    """Distance of each point of p (N, 2) to the polyline (K, 2)."""
    p = np.asarray(p, float).reshape(-1, 2)
    line = np.asarray(line, float)
    if len(line) == 1:
        return np.hypot(*(p - line[0]).T)
    a, b = line[:-1], line[1:]
    ab = b - a
    L2 = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
    t = np.clip(((p[:, None, :] - a[None]) * ab[None]).sum(-1) / L2[None], 0.0, 1.0)
    proj = a[None] + t[..., None] * ab[None]
    return np.min(np.hypot(*(p[:, None, :] - proj).transpose(2, 0, 1)), axis=1)


def kink_angle(line, tip, axis, near: tuple[float, float]) -> float | None:
    """Direction [deg] of the least-squares line through the tip and the path's vertices at
    distance near[0]..near[1] from it, counter-clockwise from the notch axis (for a notch cut
    down from the top face, positive = toward +x; for a notch along +x, negative = downward)."""
    line = np.asarray(line, float)
    tip, axis = np.asarray(tip, float), np.asarray(axis, float)
    r = np.hypot(*(line - tip).T)
    sel = (r >= near[0]) & (r <= near[1])
    if sel.sum() < 2:
        return None
    v = line[sel] - tip
    _, _, vt = np.linalg.svd(v, full_matrices=False)
    d = vt[0] if np.dot(vt[0], v.mean(axis=0)) >= 0 else -vt[0]
    return math.degrees(math.atan2(axis[0] * d[1] - axis[1] * d[0], float(np.dot(axis, d))))


def path_metrics(line, tip, axis, bbox, near) -> dict:
    """Kink, end point, the face the end is nearest, length of one path."""
    line = np.asarray(line, float)
    x0, y0, x1, y1 = bbox
    end = line[-1]
    gaps = {"bottom": end[1] - y0, "top": y1 - end[1], "left": end[0] - x0, "right": x1 - end[0]}
    face = min(gaps, key=gaps.get)
    return {"kink_angle_deg": kink_angle(line, tip, axis, near), "end": [float(end[0]), float(end[1])],
            "end_face": face, "end_face_gap": float(gaps[face]), "length": length(line),
            "vertices": int(len(line))}


def compare_paths(a, b, step: float) -> dict:
    """Mean and largest distance between polylines a and b [m] (both resampled at ``step``,
    distances from each to the other, pooled), and the distance between their end points."""
    ra, rb = resample(a, step), resample(b, step)
    dab, dba = point_to_polyline(ra, rb), point_to_polyline(rb, ra)
    both = np.concatenate([dab, dba])
    return {"mean_distance": float(both.mean()), "max_distance": float(both.max()),
            "end_distance": float(np.hypot(*(np.asarray(a)[-1] - np.asarray(b)[-1])))}


def energy_per_length(steps_surface, vertex_step, line, Gc, window=(0.2, 0.8)) -> dict | None:
    """Dissipated (surface) energy per unit crack length from the growth of a crack:
    the slope dGamma/da of a least-squares line through (a_n, Gamma_n) over the load steps
    where the crack length a_n lies in window x its final length (constant terms, the
    damage around the notch root and the diffuse damage before the peak, drop out),
    in units of Gc. vertex_step: (K,) the step at which each vertex of ``line`` was reached."""
    line = np.asarray(line, float)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))])
    vs = np.asarray(vertex_step)
    surf = np.asarray(steps_surface, float)
    a = np.array([s[vs <= n].max() if np.any(vs <= n) else 0.0 for n in range(len(surf))])
    sel = (a >= window[0] * s[-1]) & (a <= window[1] * s[-1])
    if sel.sum() < 3 or np.ptp(a[sel]) <= 0:
        return None
    slope = np.polyfit(a[sel], surf[sel], 1)[0]
    return {"slope_over_Gc": float(slope / Gc), "points": int(sel.sum()),
            "total_over_Gc_length": float(surf[-1] / (Gc * s[-1])) if s[-1] > 0 else None}


# -- DEM against FEM: one scene's two runs --------------------------------------------------

def _load_curve(run_dir: Path) -> dict | None:
    p = Path(run_dir) / "load_curve.csv"
    if not p.is_file():
        return None
    with open(p, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.asarray([float(r[k]) for r in rows]) for k in rows[0]} if rows else None


def run_polyline(run_dir, meta: dict):
    """(polyline, link) of a run with fields/cracks.csv and meta['fracture']['crack'], or None.
    The FEM file already is a polyline; the DEM's broken bonds are turned into one here with
    link = 3 R (R: the median half length of the broken bonds, as the DEM's own metrics)."""
    p = Path(run_dir) / "fields" / "cracks.csv"
    crack = (meta.get("fracture") or {}).get("crack")
    if not p.is_file() or not crack or "notch_tip" not in crack:
        return None
    c = read_cracks(p)
    xy = np.column_stack([c["x"], c["y"]])
    if len(xy) == 0:
        return None
    if meta.get("method") == "fem":
        return xy, 2.5 * float(meta["fracture"]["h_band"])
    link = 3.0 * float(crack.get("radius", 0.0) or 0.0)
    return polyline(xy, crack["notch_tip"], link), link


def compare_runs(dem_dir, dem_meta: dict, fem_dir, fem_meta: dict) -> dict | None:
    """Crack path and load comparison of a DEM run and a phase-field FEM run of one scene."""
    a, b = run_polyline(dem_dir, dem_meta), run_polyline(fem_dir, fem_meta)
    if a is None or b is None:
        return None
    (ld, link_d), (lf, link_f) = a, b
    crack = dem_meta["fracture"]["crack"]
    tip, axis = np.asarray(crack["notch_tip"]), np.asarray(crack["notch_axis"])
    lig = float(crack.get("ligament") or fem_meta["fracture"]["crack"]["ligament"])
    near = (max(link_d, link_f), 0.2 * lig)
    bbox = _bbox(fem_meta, ld, lf) if "bbox" in (fem_meta["fracture"].get("crack") or {}) else _bbox(dem_meta, ld, lf)
    out = {"dem": path_metrics(ld, tip, axis, bbox, near), "fem": path_metrics(lf, tip, axis, bbox, near),
           "kink_window": list(near), **compare_paths(ld, lf, 0.5 * min(link_d, link_f))}
    pd_, pf_ = (dem_meta.get("load_curve") or {}).get("peak_force"), (fem_meta.get("load_curve") or {}).get("peak_force")
    out["peak_dem"], out["peak_fem"] = pd_, pf_
    out["peak_ratio_fem_over_dem"] = (pf_ / pd_) if pd_ and pf_ else None
    return out


def _bbox(meta, *lines):
    """The body's bounding box: recorded by the run, or the scene's .geo, or the paths'."""
    crack = (meta.get("fracture") or {}).get("crack") or {}
    if "bbox" in crack:
        return tuple(crack["bbox"])
    geo = (meta.get("resolved_scene") or {}).get("geometry") or {}
    if geo.get("file"):
        try:
            from . import geometry
            from .scene import PACKAGE_DIR
            path = Path(geo["file"])
            if not path.is_absolute():
                path = PACKAGE_DIR.parent / path
            return tuple(geometry.describe(str(path), dict(geo.get("parameters") or {})).bbox)
        except Exception:  # a moved .geo: fall back to the paths' own box
            pass
    pts = np.vstack(lines)
    return (float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max()))


def plot_comparison(dem_dir, dem_meta, fem_dir, fem_meta, outline, path: Path) -> Path:
    """Both crack paths on the body's outline, and the load against the control variable
    (CMSD) and against the load-point displacement, one figure."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (ld, _), (lf, _) = run_polyline(dem_dir, dem_meta), run_polyline(fem_dir, fem_meta)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), gridspec_kw={"width_ratios": [2.2, 1, 1]})
    ax = axes[0]
    npz = Path(fem_dir) / "fields" / "phase_field_final.npz"
    if npz.is_file():  # the FEM's final phase field under the paths
        z = np.load(npz)
        xyd = z["xyd"]
        ax.tripcolor(xyd[:, 0] * 1e3, xyd[:, 1] * 1e3, z["triangles"], xyd[:, 2], shading="gouraud",
                     cmap="Greys", vmin=0.0, vmax=1.0, alpha=0.6)
    for poly in outline:
        poly = np.asarray(poly)
        ax.plot(np.append(poly[:, 0], poly[0, 0]) * 1e3, np.append(poly[:, 1], poly[0, 1]) * 1e3, "k-", lw=0.8)
    c = read_cracks(Path(dem_dir) / "fields" / "cracks.csv")
    ax.plot(c["x"] * 1e3, c["y"] * 1e3, ".", color="0.6", ms=2, label="DEM broken bonds")
    ax.plot(ld[:, 0] * 1e3, ld[:, 1] * 1e3, "C0-", lw=2, label="DEM crack path")
    ax.plot(lf[:, 0] * 1e3, lf[:, 1] * 1e3, "C3-", lw=2, label="FEM phase field (d >= 0.9)")
    both = np.vstack([ld, lf]) * 1e3
    span = max(np.ptp(both[:, 0]), np.ptp(both[:, 1]), 1e-9)
    ax.set_xlim(both[:, 0].min() - 0.6 * span, both[:, 0].max() + 0.6 * span)
    if outline:
        ys = np.concatenate([np.asarray(p)[:, 1] for p in outline]) * 1e3
        ax.set_ylim(ys.min() - 0.05 * span, ys.max() + 0.05 * span)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title("crack paths", fontsize=9)
    for k, (col, label) in enumerate((("control", "CMSD [um]"), ("lever", "load-point displacement [um]"))):
        ax = axes[k + 1]
        for run_dir, name, style in ((dem_dir, "DEM", "C0-"), (fem_dir, "FEM", "C3-")):
            lc = _load_curve(run_dir)
            if lc is not None and col in lc:
                ax.plot(lc[col] * 1e6, lc["force"], style, label=name)
        ax.set_xlabel(label)
        ax.set_ylabel("lever force [N/m]")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def report_section(name: str, runs, figs: Path, md: list, body: list):
    """Append a "crack paths" section to a study's report (md lines, html parts) when the
    study has a DEM run and a phase-field FEM run that both wrote a crack path."""
    import html as _html

    dem = [r for r in runs if r.meta.get("method") == "dem" and run_polyline(r.path, r.meta) is not None]
    fem = [r for r in runs if r.meta.get("method") == "fem" and run_polyline(r.path, r.meta) is not None]
    if not dem or not fem:
        return
    d, f = dem[0], fem[0]
    cmp_ = compare_runs(d.path, d.meta, f.path, f.meta)
    if cmp_ is None:
        return
    scene = d.meta.get("resolved_scene") or {}
    outline = []
    try:
        from . import geometry
        geo = (scene.get("geometry") or {})
        outline = geometry.boundary_polygons(geo["file"], geo.get("parameters") or {})
    except Exception:  # the outline is decoration; a missing .geo must not cost the section
        outline = []
    slug = "".join(ch if ch.isalnum() else "-" for ch in name.lower())
    png = plot_comparison(d.path, d.meta, f.path, f.meta, outline, figs / f"{slug}-cracks.png")
    lines = section_lines(cmp_)
    md += [f"### {name}: crack paths, DEM against phase-field FEM", ""] + lines + ["", f"![cracks](figures/{png.name})", ""]
    import base64
    img = "data:image/png;base64," + base64.b64encode(png.read_bytes()).decode()
    body.append(f"<h3>{_html.escape(name)}: crack paths, DEM against phase-field FEM</h3>"
                + _lines_html(lines) + f"<figure><img src=\"{img}\" alt=\"cracks\"></figure>")


def _lines_html(lines: list[str]) -> str:
    """The section's markdown lines as HTML: the pipe table as a table, the rest as paragraphs."""
    import html as _html
    rows = [ln for ln in lines if ln.startswith("|") and not ln.startswith("|---")]
    cells = [[_html.escape(c.strip()) for c in ln.strip("|").split("|")] for ln in rows]
    table = ""
    if cells:
        table = ("<table><tr>" + "".join(f"<th>{c}</th>" for c in cells[0]) + "</tr>"
                 + "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in cells[1:]) + "</table>")
    text = "".join(f"<p>{_html.escape(ln)}</p>" for ln in lines if ln.strip() and not ln.startswith("|"))
    return table + text


def section_lines(c: dict) -> list[str]:
    def pt(p):
        return f"({p[0] * 1e3:.1f}, {p[1] * 1e3:.1f}) mm"

    def ang(v):
        return "n/a" if v is None else f"{v:+.1f} deg"
    rows = ["| | DEM | FEM |", "|---|---|---|",
            f"| kink at the notch | {ang(c['dem']['kink_angle_deg'])} | {ang(c['fem']['kink_angle_deg'])} |",
            f"| end point | {pt(c['dem']['end'])} ({c['dem']['end_face']}) | {pt(c['fem']['end'])} ({c['fem']['end_face']}) |",
            f"| path length | {c['dem']['length'] * 1e3:.1f} mm | {c['fem']['length'] * 1e3:.1f} mm |",
            f"| peak load | {_num(c['peak_dem'])} N/m | {_num(c['peak_fem'])} N/m |", "",
            f"Path distance: mean {c['mean_distance'] * 1e3:.2f} mm, max {c['max_distance'] * 1e3:.2f} mm; "
            f"end points {c['end_distance'] * 1e3:.2f} mm apart; peak load FEM/DEM "
            f"{_num(c['peak_ratio_fem_over_dem'], '.3f')}. Kink: least-squares direction of the path "
            f"{c['kink_window'][0] * 1e3:.1f}..{c['kink_window'][1] * 1e3:.1f} mm from the notch tip, "
            "counter-clockwise from the notch axis."]
    return rows


def _num(v, fmt=".1f"):
    return "n/a" if v is None else format(v, fmt)

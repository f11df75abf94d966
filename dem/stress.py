"""Stress recovery on the virtual triangle mesh of the disc centres (thesis 5.3).

Virtual mesh (5.3.1): the Delaunay triangulation (scipy.spatial.Delaunay) of the
REFERENCE disc centres, counter-clockwise, without the triangles that have an edge
longer than the bond reach (R_i + R_j + tol, or a given length), so that notches, holes
and convex-hull slivers stay open.

Per triangle (one Gauss point at the centroid, as the thesis):
    F = Ds Dm^-1, Dm = [X2 - X1, X3 - X1] (reference), Ds = [x2 - x1, x3 - x1] (current)
plane strain (F_zz = 1), and either
    neo-Hookean (5.11-5.12):  tau = mu (B - I) + lambda ln J I,  B = F F^T, J = det F
    Hencky:                   tau = lambda tr(h) I + 2 mu h,  h = ln V = (1/2) ln B
with sigma = tau / J (Cauchy, Pa). Both give sigma_zz too (plane strain), used in the
von Mises stress. Stress arrays are (T, 4): xx, yy, xy, zz.

Interpolation to any point (what `compare` uses at probes): displacement linearly on the
reference triangle containing the point (exact for a linear displacement field); a
point in no kept triangle (outside the centres' hull, in a dropped triangle near a
boundary) takes the linear field of the nearest kept triangle (extrapolation, still
exact for linear fields). Stress either per triangle (piecewise constant) or averaged
to the nodes (area-weighted) and interpolated linearly ("nodal").
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.spatial import Delaunay, cKDTree

from .errors import DemInputError

STRESS_MODELS = ("neo-hookean", "hencky")


@dataclass(frozen=True)
class VirtualMesh:
    """Triangles of reference centres (struct of arrays).

    reference (N, 2) m       reference centres (the mesh nodes)
    triangles (T, 3) int64   node indices, counter-clockwise
    Dm_inv    (T, 2, 2) 1/m  inverse reference edge matrix per triangle
    area      (T,) m^2       reference area
    dropped   int            how many Delaunay triangles were dropped (edge too long)
    """

    reference: np.ndarray
    triangles: np.ndarray
    Dm_inv: np.ndarray
    area: np.ndarray
    dropped: int = 0

    @property
    def centroid(self) -> np.ndarray:
        return self.reference[self.triangles].mean(axis=1)


def virtual_mesh(reference, radius=None, tolerance: float = 0.0, max_edge=None) -> VirtualMesh:
    """Delaunay mesh of the reference centres without the triangles that span gaps.

    reference (N, 2) m. An edge (i, j) is allowed if |X_i - X_j| <= R_i + R_j + tolerance
    (radius (N,) or scalar m), or <= max_edge (m) if that is given instead. A triangle
    with any longer edge is dropped (notches, holes, hull slivers).
    """
    X = np.ascontiguousarray(np.asarray(reference, dtype=np.float64))
    if X.ndim != 2 or X.shape[1] != 2 or X.shape[0] < 3:
        raise DemInputError(f"reference must be (N >= 3, 2), got {X.shape}")
    d = X - X.mean(axis=0)
    if np.linalg.svd(d, compute_uv=False)[-1] <= 1e-9 * max(float(np.abs(d).max()), 1e-300) * np.sqrt(X.shape[0]):
        raise DemInputError(f"the {X.shape[0]} disc centres lie on one line (a single row): no triangles "
                            "for stress recovery; the disc radius is too large for the body")
    tri = Delaunay(X).simplices.astype(np.int64)
    a, b, c = X[tri[:, 0]], X[tri[:, 1]], X[tri[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    cw = cross < 0
    tri[cw] = tri[cw][:, [0, 2, 1]]
    ok = np.ones(tri.shape[0], dtype=bool)
    for p, q in ((0, 1), (1, 2), (2, 0)):
        L = np.linalg.norm(X[tri[:, q]] - X[tri[:, p]], axis=1)
        if max_edge is not None:
            reach = float(max_edge)
        else:
            if radius is None:
                raise DemInputError("virtual_mesh needs radius (with tolerance) or max_edge")
            r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (X.shape[0],))
            reach = r[tri[:, p]] + r[tri[:, q]] + tolerance
        ok &= L <= reach * (1 + 1e-12)
    ok &= np.abs(cross) > 1e-14 * np.max(np.abs(cross))
    tri = np.ascontiguousarray(tri[ok])
    if tri.shape[0] == 0:
        raise DemInputError("the virtual mesh has no triangle: bond reach too short")
    a, b, c = X[tri[:, 0]], X[tri[:, 1]], X[tri[:, 2]]
    Dm = np.stack([np.column_stack([b[:, 0] - a[:, 0], c[:, 0] - a[:, 0]]),
                   np.column_stack([b[:, 1] - a[:, 1], c[:, 1] - a[:, 1]])], axis=1)
    return VirtualMesh(reference=X, triangles=tri, Dm_inv=np.ascontiguousarray(np.linalg.inv(Dm)),
                       area=0.5 * np.abs(np.linalg.det(Dm)), dropped=int((~ok).sum()))


# ----------------------------------------------------------------------------- kernels
@njit(cache=True)
def triangle_F(pos, tri, Dm_inv, t):
    """Deformation gradient (F11, F12, F21, F22) of triangle t at positions pos."""
    i, j, k = tri[t, 0], tri[t, 1], tri[t, 2]
    a11 = pos[j, 0] - pos[i, 0]
    a12 = pos[k, 0] - pos[i, 0]
    a21 = pos[j, 1] - pos[i, 1]
    a22 = pos[k, 1] - pos[i, 1]
    m = Dm_inv[t]
    return (a11 * m[0, 0] + a12 * m[1, 0], a11 * m[0, 1] + a12 * m[1, 1],
            a21 * m[0, 0] + a22 * m[1, 0], a21 * m[0, 1] + a22 * m[1, 1])


@njit(cache=True)
def neo_hookean_cauchy(F11, F12, F21, F22, mu, lam):
    """Plane-strain neo-Hookean Cauchy stress (sxx, syy, sxy, szz), eq. 5.11-5.12."""
    J = F11 * F22 - F12 * F21
    B11 = F11 * F11 + F12 * F12
    B22 = F21 * F21 + F22 * F22
    B12 = F11 * F21 + F12 * F22
    p = lam * math.log(J)
    return ((mu * (B11 - 1.0) + p) / J, (mu * (B22 - 1.0) + p) / J, mu * B12 / J, p / J)


@njit(cache=True)
def hencky_cauchy(F11, F12, F21, F22, mu, lam):
    """Plane-strain Hencky Cauchy stress (sxx, syy, sxy, szz): tau = lam tr h I + 2 mu h."""
    J = F11 * F22 - F12 * F21
    B11 = F11 * F11 + F12 * F12
    B22 = F21 * F21 + F22 * F22
    B12 = F11 * F21 + F12 * F22
    # eigen-decomposition of the symmetric 2x2 B
    m = 0.5 * (B11 + B22)
    d = math.sqrt(0.25 * (B11 - B22) ** 2 + B12 * B12)
    l1 = m + d
    l2 = m - d
    h1 = 0.5 * math.log(l1)
    h2 = 0.5 * math.log(l2)
    if d > 1e-14 * m:
        c2 = (B11 - B22) / (2.0 * d)       # cos 2 alpha
        s2 = B12 / d                       # sin 2 alpha
    else:
        c2 = 1.0
        s2 = 0.0
    hm = 0.5 * (h1 + h2)
    hd = 0.5 * (h1 - h2)
    hxx = hm + hd * c2
    hyy = hm - hd * c2
    hxy = hd * s2
    tr = h1 + h2                           # h_zz = 0 in plane strain
    return ((lam * tr + 2 * mu * hxx) / J, (lam * tr + 2 * mu * hyy) / J, 2 * mu * hxy / J, lam * tr / J)


@njit(cache=True)
def von_mises(sxx, syy, sxy, szz):
    """sqrt(3 J2) of a plane-strain stress state (Pa)."""
    return math.sqrt(0.5 * ((sxx - syy) ** 2 + (syy - szz) ** 2 + (szz - sxx) ** 2) + 3.0 * sxy * sxy)


@njit(cache=True)
def _recover(pos, tri, Dm_inv, mu, lam, hencky, out):
    for t in range(tri.shape[0]):
        F11, F12, F21, F22 = triangle_F(pos, tri, Dm_inv, t)
        if hencky:
            s = hencky_cauchy(F11, F12, F21, F22, mu, lam)
        else:
            s = neo_hookean_cauchy(F11, F12, F21, F22, mu, lam)
        out[t, 0], out[t, 1], out[t, 2], out[t, 3] = s


@njit(cache=True)
def _gradients(pos, tri, Dm_inv, out):
    for t in range(tri.shape[0]):
        out[t, 0], out[t, 1], out[t, 2], out[t, 3] = triangle_F(pos, tri, Dm_inv, t)


def lame(E: float, nu: float) -> tuple[float, float]:
    """(mu, lambda) in Pa from E (Pa) and nu."""
    return E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))


def deformation_gradient(mesh: VirtualMesh, position) -> np.ndarray:
    """(T, 2, 2) F per triangle at the current centres position (N, 2)."""
    out = np.empty((mesh.triangles.shape[0], 4))
    _gradients(np.ascontiguousarray(position, dtype=np.float64), mesh.triangles, mesh.Dm_inv, out)
    return out.reshape(-1, 2, 2)


def recover_stress(mesh: VirtualMesh, position, E: float, nu: float, model: str = "neo-hookean") -> np.ndarray:
    """(T, 4) Cauchy stress (xx, yy, xy, zz) in Pa per triangle at the current centres."""
    if model not in STRESS_MODELS:
        raise DemInputError(f"stress model must be one of {STRESS_MODELS}, got {model!r}")
    mu, lam = lame(E, nu)
    out = np.empty((mesh.triangles.shape[0], 4))
    _recover(np.ascontiguousarray(position, dtype=np.float64), mesh.triangles, mesh.Dm_inv,
             mu, lam, model == "hencky", out)
    return out


def nodal_average(mesh: VirtualMesh, values) -> np.ndarray:
    """Area-weighted average of per-triangle values (T, ...) at the nodes (N, ...);
    nodes in no triangle get NaN."""
    v = np.asarray(values, dtype=np.float64)
    n = mesh.reference.shape[0]
    acc = np.zeros((n,) + v.shape[1:])
    w = np.zeros(n)
    wa = mesh.area.reshape((-1,) + (1,) * (v.ndim - 1)) * v
    for c in range(3):
        np.add.at(acc, mesh.triangles[:, c], wa)
        np.add.at(w, mesh.triangles[:, c], mesh.area)
    with np.errstate(invalid="ignore", divide="ignore"):
        return acc / w.reshape((-1,) + (1,) * (v.ndim - 1))


@dataclass(frozen=True)
class PointLocation:
    """Where sample points sit on the virtual mesh (reference configuration).

    triangle (P,) int64   kept triangle used for each point
    weights  (P, 3)       barycentric weights (may be outside [0, 1] when extrapolating)
    inside   (P,) bool    True if the point lies in that triangle (no extrapolation)
    """

    triangle: np.ndarray
    weights: np.ndarray
    inside: np.ndarray


def _barycentric(X, tri, t, p):
    a = X[tri[t, 0]]
    Dm = np.stack([X[tri[t, 1]] - a, X[tri[t, 2]] - a], axis=-1)     # (P, 2, 2)
    lam = np.linalg.solve(Dm, (p - a)[..., None])[..., 0]
    return np.column_stack([1.0 - lam.sum(axis=1), lam])


def locate_points(mesh: VirtualMesh, points, candidates: int = 12) -> PointLocation:
    """Find, for each point (P, 2) m, the kept triangle that contains it or the nearest."""
    P = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    X, tri = mesh.reference, mesh.triangles
    cent = mesh.centroid
    k = min(candidates, tri.shape[0])
    _, cand = cKDTree(cent).query(P, k=k)
    cand = np.asarray(cand).reshape(P.shape[0], k)
    best_t = np.empty(P.shape[0], dtype=np.int64)
    best_w = np.empty((P.shape[0], 3))
    inside = np.zeros(P.shape[0], dtype=bool)
    best_d = np.full(P.shape[0], np.inf)
    for c in range(k):
        t = cand[:, c]
        w = _barycentric(X, tri, t, P)
        # distance outside the triangle, measured by how negative the weights are,
        # scaled to length by the triangle size
        size = np.sqrt(mesh.area[t])
        d = np.maximum(0.0, -w.min(axis=1)) * size
        better = d < best_d - 1e-15 * size
        best_d = np.where(better, d, best_d)
        best_t = np.where(better, t, best_t)
        best_w = np.where(better[:, None], w, best_w)
    inside = best_d <= 1e-12 * np.sqrt(mesh.area[best_t])
    return PointLocation(best_t, best_w, inside)


def interpolate_nodal(mesh: VirtualMesh, location: PointLocation, nodal_values) -> np.ndarray:
    """Linear interpolation of node values (N, ...) at located points -> (P, ...)."""
    v = np.asarray(nodal_values, dtype=np.float64)
    nodes = mesh.triangles[location.triangle]                  # (P, 3)
    w = location.weights.reshape(location.weights.shape + (1,) * (v.ndim - 1))
    return np.sum(w * v[nodes], axis=1)


def interpolate_displacement(mesh: VirtualMesh, position, points, location=None) -> np.ndarray:
    """Displacement (P, 2) m at reference points (P, 2): linear on the virtual mesh."""
    loc = location if location is not None else locate_points(mesh, points)
    u = np.asarray(position, dtype=np.float64) - mesh.reference
    return interpolate_nodal(mesh, loc, u)


def interpolate_stress(mesh: VirtualMesh, stress, points, mode: str = "triangle", location=None) -> np.ndarray:
    """Stress (P, 4) Pa at reference points from per-triangle stress (T, 4).

    mode "triangle": the value of the containing (or nearest) triangle; "nodal": the
    area-weighted nodal average interpolated linearly."""
    loc = location if location is not None else locate_points(mesh, points)
    s = np.asarray(stress, dtype=np.float64)
    if mode == "triangle":
        return s[loc.triangle]
    if mode == "nodal":
        return interpolate_nodal(mesh, loc, nodal_average(mesh, s))
    raise DemInputError(f"stress interpolation mode must be 'triangle' or 'nodal', got {mode!r}")

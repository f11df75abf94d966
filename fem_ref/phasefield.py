"""Quasi-static phase-field fracture (variational, Francfort-Marigo regularised), 2D plane strain.

Energy (unit thickness), u the displacement, d in [0, 1] the phase field:

    E(u, d) = int g(d) psi+(eps) + psi-(eps) dx
              + Gc / (4 c_w) int ( w(d) / l + l |grad d|^2 ) dx  - (work of the loads)

    g(d) = (1 - d)^2 + k_res,   AT2: w = d^2, c_w = 1/2;   AT1: w = d, c_w = 2/3.

Splits of the strain energy (plane strain, eps_zz = 0, K = lambda + 2 mu / 3 the 3D bulk modulus):
  ``none``   psi+ = psi, psi- = 0 (cracks also grow in compression);
  ``amor``   (Amor, Marigo & Maurini 2009) psi+ = K/2 <tr eps>+^2 + mu dev eps : dev eps,
             psi- = K/2 <tr eps>-^2;
  ``miehe``  (Miehe, Welschinger & Hofacker 2010) psi+ = lambda/2 <tr eps>+^2 + mu sum <e_i>+^2
             over the principal strains e_i, psi- the rest;
  ``rankine`` the stress degraded isotropically, the damage driven by <sigma_1>^2 / (2 E) of
             the largest principal stress only (Wu 2017; Miehe, Schaenzel & Ulmer 2015): no
             damage from the shear and Poisson strain of compression (under a support), as the
             DEM's stress initiation; open cracks also lose their compressive stiffness.

Irreversibility:
  ``history`` (AT2 only; Miehe, Hofacker & Welschinger 2010): the damage is driven by
             H = max over the past of psi+, a cell-wise field (exact for P1 displacements,
             whose strain is constant per cell); the damage problem is then linear;
  ``bounds`` d_{n-1} <= d <= 1 by PETSc's reduced-space VI Newton (``vinewtonrsls``); the only
             choice for AT1, whose d >= 0 is not automatic.

Alternate minimisation per load step: solve u at fixed d (Newton; the split makes it
piecewise linear), then d at fixed u, until the largest nodal change of d in a sweep is
below ``tol`` (default 1e-4) after at least two sweeps; ``max_sweeps`` bounds it. A step that
hits it is undone and bisected, up to ``max_cuts`` times; one that still does not converge is
counted in ``Result.unconverged_steps``, not hidden.

Loading:
  ``displacements``: Dirichlet values proportional to the load parameter (displacement control);
  ``tractions`` + ``control``: a lever force F spread as uniform tractions w_g F / length_g
  on groups, F found with the displacements so that a linear combination of point
  displacements (e.g. a crack-mouth sliding displacement) equals the step's target:
  a bordered Newton, two back-substitutions with one factorisation per iteration.

Serial only (one MPI rank). P1 for u and d (the usual choice; the length scale is resolved
by the mesh, h <= l / 2 in the crack band).
"""
from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from typing import Optional, Sequence, Tuple

import numpy as np

from .errors import FemDivergenceError, FemInputError

MODELS = ("AT1", "AT2")
SPLITS = ("none", "amor", "miehe", "rankine")
IRREVERSIBILITY = ("history", "bounds")
C_W = {"AT1": 2.0 / 3.0, "AT2": 0.5}
RIDGE = 0.9  # d on the crack ridge


def length_from_strength(model: str, E: float, Gc: float, sigma_c: float) -> float:
    """The length scale that makes the homogeneous uniaxial solution peak at sigma_c
    (Pham, Amor, Marigo & Maurini 2011; Tanne, Li, Bourdin, Marigo & Maurini 2018, table 1):
    AT1 elastic until sigma_c = sqrt(3 Gc E / (8 l)), so l = 3 E Gc / (8 sigma_c^2);
    AT2 peaks at d = 1/4 with sigma_c = (3/16) sqrt(3 Gc E / l), so l = 27 E Gc / (256 sigma_c^2)."""
    if model == "AT1":
        return 3.0 * E * Gc / (8.0 * sigma_c ** 2)
    return 27.0 * E * Gc / (256.0 * sigma_c ** 2)


def effective_toughness_factor(model: str, h: float, l: float) -> float:
    """Gc_eff / Gc of the P1 discretisation for a crack along element edges (Bourdin,
    Francfort & Marigo 2008, J. Elasticity 91: AT2 1 + h / (2 l); Tanne et al. 2018: AT1 1 + 3 h / (8 l))."""
    return 1.0 + (h / (2.0 * l) if model == "AT2" else 3.0 * h / (8.0 * l))


@dataclass(frozen=True)
class Dirichlet:
    """u[component] = value + rate x load parameter on a group's facets (component 0 = x, 1 = y)."""

    group: str
    component: int
    rate: float = 0.0
    value: float = 0.0


@dataclass(frozen=True)
class ControlPoint:
    x: float
    y: float
    component: int
    weight: float


@dataclass(frozen=True)
class Probe:
    name: str
    x: float
    y: float


@dataclass(frozen=True)
class PhaseFieldProblem:
    """mesh_file: gmsh .msh (fem_ref.mesh.read_msh); groups: name -> (dim, tag) or tag.
    targets: the load parameter at each step (displacement control: the Dirichlet rate
    multiplies it; control: the control value). tractions: (group, weight) pairs of a
    lever (weights normalised here); reaction_group: where the reaction force of a
    displacement-controlled run is summed (component ``reaction_component``).
    elastic_zones: (group, radius): cells within radius of the group's facets get no
    damage driving force (steel platens on concrete)."""

    mesh_file: str
    groups: dict
    E: float
    nu: float
    Gc: float
    length: float
    targets: Tuple[float, ...]
    model: str = "AT2"
    split: str = "amor"
    irreversibility: str = "history"
    dirichlet: Tuple[Dirichlet, ...] = ()
    tractions: Tuple[Tuple[str, float], ...] = ()
    control: Tuple[ControlPoint, ...] = ()
    reaction_group: Optional[str] = None
    reaction_component: int = 1
    elastic_zones: Tuple[Tuple[str, float], ...] = ()
    probes: Tuple[Probe, ...] = ()
    tol: float = 1e-4
    max_sweeps: int = 500
    max_cuts: int = 0        # bisections of a load step whose alternate minimisation does not converge
    k_res: float = 1e-6
    fields_dir: Optional[str] = None
    field_every: int = 0  # write u, d every n steps (0: first and last only)
    h_band: Optional[float] = None  # the element size claimed in the crack band (checked against l)

    def __post_init__(self):
        if self.model not in MODELS:
            raise FemInputError(f"fem.phase_field_model: {self.model!r} is not one of {MODELS}")
        if self.split not in SPLITS:
            raise FemInputError(f"fem.phase_field_split: {self.split!r} is not one of {SPLITS}")
        if self.irreversibility not in IRREVERSIBILITY:
            raise FemInputError(f"fem.phase_field_irreversibility: {self.irreversibility!r} is not one of "
                                f"{IRREVERSIBILITY}")
        if self.model == "AT1" and self.irreversibility != "bounds":
            raise FemInputError("fem.phase_field_irreversibility: AT1 needs \"bounds\" (its d >= 0 and "
                                "irreversibility are bound constraints)")
        for name in ("E", "Gc", "length"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                key = {"E": "material.E", "Gc": "material.fracture_energy", "length": "fem.phase_field_length"}[name]
                raise FemInputError(f"{key}: must be a positive finite number, got {v!r}")
        if not -1.0 < self.nu < 0.5:
            raise FemInputError(f"material.nu: must lie in (-1, 0.5), got {self.nu}")
        if len(self.targets) == 0:
            raise FemInputError("fem.steps: no load steps")
        if not (isinstance(self.max_sweeps, int) and self.max_sweeps >= 2):
            raise FemInputError(f"fem.phase_field_max_sweeps: must be an integer >= 2, got {self.max_sweeps!r}")
        if not (isinstance(self.max_cuts, int) and 0 <= self.max_cuts <= 10):
            raise FemInputError(f"fem.phase_field_max_cuts: must be an integer in [0, 10], got {self.max_cuts!r}")
        if self.tractions and not self.control:
            raise FemInputError("loads.lever.control: a lever in a phase-field run needs control points")


@dataclass
class PhaseFieldResult:
    targets: np.ndarray
    force: np.ndarray            # lever force F, or reaction on reaction_group [N/m]
    control: np.ndarray          # the control value (lever runs) or the load parameter
    load_point: np.ndarray       # lever displacement sum w_g mean drop (lever) or load parameter
    elastic: np.ndarray
    surface: np.ndarray          # Gc/(4 c_w) int (w/l + l |grad d|^2) [J/m]
    external_work: np.ndarray
    sweeps: np.ndarray
    unconverged_steps: int
    cuts: int                    # bisections of load steps (advance())
    probes: dict                 # name -> {"x","y","ux","uy"} arrays over steps
    ridge: dict                  # nodes that reached d >= RIDGE: x, y, step, t (target at first reach)
    d_max: np.ndarray
    d_nodes: np.ndarray          # (N, 3): x, y, d at the end
    triangles: np.ndarray        # (C, 3) indices into d_nodes (for plots)
    num_cells: int
    num_dofs: int
    h_min_band: float
    h_ridge: float               # mean edge length of cells on the ridge
    field_files: tuple
    timings: dict
    versions: dict
    notes: list = field(default_factory=list)


def _psi(split, e, lmbda, mu, ufl):
    """(psi+, psi-) for the 2x2 plane-strain strain e."""
    tr = ufl.tr(e)

    def pos(x):
        return 0.5 * (x + abs(x))

    def neg(x):
        return 0.5 * (x - abs(x))
    if split in ("none", "rankine"):  # rankine: degraded isotropically, driven by _rankine_drive
        return 0.5 * lmbda * tr ** 2 + mu * ufl.inner(e, e), 0.0 * tr
    if split == "amor":
        K = lmbda + 2.0 * mu / 3.0
        dev2 = ufl.inner(e, e) - tr ** 2 / 3.0  # dev:dev of the 3D strain with eps_zz = 0
        return 0.5 * K * pos(tr) ** 2 + mu * dev2, 0.5 * K * neg(tr) ** 2
    # spectral: principal strains of the 2x2 block (the third, eps_zz = 0, adds nothing)
    half = 0.5 * (e[0, 0] - e[1, 1])
    rad = ufl.sqrt(half ** 2 + e[0, 1] ** 2 + 1e-24)
    e1, e2 = 0.5 * tr + rad, 0.5 * tr - rad
    plus = 0.5 * lmbda * pos(tr) ** 2 + mu * (pos(e1) ** 2 + pos(e2) ** 2)
    minus = 0.5 * lmbda * neg(tr) ** 2 + mu * (neg(e1) ** 2 + neg(e2) ** 2)
    return plus, minus


def _rankine_drive(e, lmbda, mu, E, ufl):
    """<sigma_1>^2 / (2 E): sigma_1 the largest in-plane principal stress of the undamaged
    material (Wu 2017, JMPS 103; Miehe, Schaenzel & Ulmer 2015, CMAME 294). In uniaxial
    tension it equals psi, so the strength relation of length_from_strength still holds."""
    s0 = lmbda * ufl.tr(e) * ufl.Identity(2) + 2 * mu * e
    s1 = 0.5 * (s0[0, 0] + s0[1, 1]) + ufl.sqrt(0.25 * (s0[0, 0] - s0[1, 1]) ** 2 + s0[0, 1] ** 2 + 1e-300 * E ** 2)
    return 0.5 * (0.5 * (s1 + abs(s1))) ** 2 / E


def _lu(comm, A, prefix):
    from petsc4py import PETSc
    ksp = PETSc.KSP().create(comm)
    ksp.setOperators(A)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    if PETSc.Sys.hasExternalPackage("mumps"):
        ksp.getPC().setFactorSolverType("mumps")
    ksp.setOptionsPrefix(prefix)
    ksp.setFromOptions()
    return ksp


def _group_tag(groups, name, key):
    if name not in groups:
        raise FemInputError(f"{key}: group {name!r} is not in the mesh (groups: {', '.join(sorted(groups))})")
    g = groups[name]
    return int(g[1]) if isinstance(g, (tuple, list)) else int(g)


def solve(problem: PhaseFieldProblem, progress=None, comm=None, log=None) -> PhaseFieldResult:
    """Run the load steps of ``problem``; see the module docstring. ``log(line)``, if given,
    gets one line per load step (target, sweeps, force, largest d, CPU time)."""
    from mpi4py import MPI
    comm = comm or MPI.COMM_WORLD
    if comm.size != 1:
        raise FemInputError("fem.fracture: the phase-field solver runs on one MPI rank")
    t_start, c_start = _time.perf_counter(), _time.process_time()
    pf = _PhaseField(problem, comm)
    t_setup = _time.perf_counter() - t_start
    for n, target in enumerate(problem.targets):
        sweeps, converged, substeps = pf.advance(n, target)
        pf.record(n, target, sweeps)
        if progress is not None:
            progress(n + 1, len(problem.targets))
        if log is not None:
            cut = f" in {substeps} substeps" if substeps > 1 else ""
            log(f"step {n + 1}/{len(problem.targets)} target {target:.6g} sweeps {sweeps}{cut}"
                f"{'' if converged else ' (max)'} "
                f"force {pf.out['force'][n]:.6g} d_max {pf.out['dmax'][n]:.4f} surface {pf.out['surface'][n]:.6g} "
                f"cpu {_time.process_time() - c_start:.1f} s wall {_time.perf_counter() - t_start:.1f} s")
    wall, cpu = _time.perf_counter() - t_start, _time.process_time() - c_start
    return pf.result({"setup": t_setup, "solve": wall - t_setup, "wall": wall, "cpu": cpu})


class _PhaseField:
    """The set-up (mesh sizes, spaces, forms, boundary conditions, the lever, the two
    solvers) and the stages of one load step (alternate minimisation, outputs)."""

    def __init__(self, problem: PhaseFieldProblem, comm):
        from . import compat
        self.p, self.comm, self.compat = problem, comm, compat
        self._mesh()
        self._check_length()
        self._spaces()
        self._elastic_zones()
        self._forms()
        self._dirichlet()
        self._lever()
        self._points()
        self._displacement_solver()
        self._damage_solver()
        self._outputs()

    # -- set-up ----------------------------------------------------------------------------

    def _mesh(self):
        """The mesh, its groups, and the longest edge (h_cell) and midpoint of each cell."""
        from .mesh import read_msh
        p, compat = self.p, self.compat
        md = read_msh(p.mesh_file, self.comm)
        self.msh, self.ft = md.mesh, md.facet_tags
        msh = self.msh
        self.groups = dict(p.groups) if p.groups else dict(md.groups)
        self.tdim = tdim = msh.topology.dim
        msh.topology.create_connectivity(tdim - 1, tdim)
        msh.topology.create_connectivity(tdim, 0)
        self.ncells = ncells = compat.num_owned_cells(msh)
        gdm = compat.geometry_dofmap(msh)
        cx = msh.geometry.x[:, :2][gdm[:ncells]]
        self.edges = np.stack([np.linalg.norm(cx[:, i] - cx[:, (i + 1) % cx.shape[1]], axis=1)
                               for i in range(cx.shape[1])], axis=1)
        self.h_cell = self.edges.max(axis=1)
        self.mid = cx.mean(axis=1)
        self.h_min_band = float(self.h_cell.min())

    def _check_length(self):
        """h <= l / 2 in the crack band: the claimed band size and the smallest element."""
        p = self.p
        if p.h_band is not None and p.h_band > 0.5 * p.length * (1 + 1e-9):
            raise FemInputError(f"fem.phase_field_length: {p.length:g} m is below 2 x the crack band's element size "
                                f"{p.h_band:g} m (h <= l/2 is needed to resolve the phase field); refine the band or raise it")
        if self.h_min_band > 0.5 * p.length * 1.5:
            raise FemInputError(f"fem.phase_field_length: {p.length:g} m is not resolved: the smallest element is "
                                f"{self.h_min_band:g} m, h <= l/2 is needed; refine the band or raise it")

    def _spaces(self):
        import dolfinx
        import ufl
        compat, msh = self.compat, self.msh
        self.V = compat.vector_space(msh, "Lagrange", 1)
        self.Vd = compat.scalar_space(msh, "Lagrange", 1)
        self.W0 = compat.scalar_space(msh, "DG", 0)
        self.u, self.du_t, self.v = dolfinx.fem.Function(self.V), ufl.TrialFunction(self.V), ufl.TestFunction(self.V)
        self.d, self.dd_t, self.q = dolfinx.fem.Function(self.Vd), ufl.TrialFunction(self.Vd), ufl.TestFunction(self.Vd)
        self.H = dolfinx.fem.Function(self.W0)       # history of psi+ (AT2 history) or unused
        self.active = dolfinx.fem.Function(self.W0)  # 0 in elastic zones
        self.w0_dofs = compat.cell_dofs(self.W0.dofmap)[:self.ncells, 0]
        self.bs = self.V.dofmap.index_map_bs
        self.nloc = self.V.dofmap.index_map.size_local * self.bs

    def _elastic_zones(self):
        """active = 0 in cells within each zone's radius of its group's facets."""
        act = np.ones(self.ncells)
        for gname, radius in self.p.elastic_zones:
            tag = _group_tag(self.groups, gname, "dem.elastic_platens")
            facets = self.ft.indices[self.ft.values == tag]
            pts = _facet_points(self.Vd, facets, self.compat)
            if len(pts):
                from scipy.spatial import cKDTree
                dist, _ = cKDTree(pts).query(self.mid)
                act[dist <= radius] = 0.0
        self.active.x.array[self.w0_dofs] = act

    def _forms(self):
        """The energy E(u, d) of the module docstring, its derivatives in u and d, and the
        damage driving force evaluated per cell (the history update)."""
        import ufl
        p, compat, u, d = self.p, self.compat, self.u, self.d
        E, nu = p.E, p.nu
        mu = E / (2 * (1 + nu))
        lmbda = E * nu / ((1 + nu) * (1 - 2 * nu))
        cw = C_W[p.model]
        Gc, l = p.Gc, p.length

        def eps(w):
            return ufl.sym(ufl.grad(w))

        g = (1 - d) ** 2 + p.k_res
        ev = ufl.variable(eps(u))
        psi_p, psi_m = _psi(p.split, ev, lmbda, mu, ufl)
        psi = g * psi_p + psi_m
        sigma = ufl.diff(psi, ev)
        dx = ufl.dx(metadata={"quadrature_degree": 2})
        F_u = ufl.inner(sigma, eps(self.v)) * dx
        J_u = ufl.derivative(F_u, u, self.du_t)
        wfun = d if p.model == "AT1" else d ** 2
        surface_density = Gc / (4 * cw) * (wfun / l + l * ufl.inner(ufl.grad(d), ufl.grad(d)))
        drive_now = _rankine_drive(eps(u), lmbda, mu, E, ufl) if p.split == "rankine" else psi_p
        drive = self.H if p.irreversibility == "history" else drive_now
        Ed = (g * self.active * drive) * dx + surface_density * dx
        F_d = ufl.derivative(Ed, d, self.q)
        J_d = ufl.derivative(F_d, d, self.dd_t)
        self.forms = {k: compat.form(f) for k, f in (("Fu", F_u), ("Ju", J_u), ("Fd", F_d), ("Jd", J_d),
                                                      ("el", psi * dx), ("surf", surface_density * dx))}
        self.psi_expr = compat.expression(drive_now, compat.interpolation_points(self.W0))
        self.cells = np.arange(self.ncells, dtype=np.int32)

    def _dirichlet(self):
        """Homogeneous conditions for the Newton increments (bcs); the values are set on u
        directly (bc_sets: dofs and condition)."""
        import dolfinx
        self.bcs, self.bc_sets = [], []
        for i, bc in enumerate(self.p.dirichlet):
            tag = _group_tag(self.groups, bc.group, f"supports[{i}].group")
            facets = self.ft.indices[self.ft.values == tag]
            Vi = self.V.sub(bc.component)
            dofs = dolfinx.fem.locate_dofs_topological(Vi, self.tdim - 1, facets)
            self.bcs.append(dolfinx.fem.dirichletbc(self.compat.scalar_type(0.0), dofs, Vi))
            self.bc_sets.append((np.asarray(dofs).reshape(-1), bc))

    def apply_bc_values(self, lam):
        for dofs, bc in self.bc_sets:
            self.u.x.array[dofs] = bc.value + bc.rate * lam

    def _lever(self):
        """f_unit: the lever's unit load vector, uniform tractions w_g / length_g with
        sum w_g = 1, downward."""
        import ufl
        p, compat, msh = self.p, self.compat, self.msh
        self.uvec = compat.petsc_vec(self.u)
        self.f_unit = f_unit = self.uvec.duplicate()
        f_unit.set(0.0)
        if not p.tractions:
            return
        wsum = sum(w for _, w in p.tractions)
        ds = ufl.Measure("ds", domain=msh, subdomain_data=self.ft)
        Lf = 0
        for gname, wg in p.tractions:
            tag = _group_tag(self.groups, gname, "loads.lever.groups")
            one = compat.constant(msh, 1.0)
            length_g = compat.assemble_scalar(compat.form(one * ds(tag)), self.comm)
            Lf = Lf + (-(wg / wsum) / length_g) * self.v[1] * ds(tag)
        compat.assemble_vector(f_unit, compat.form(Lf))
        compat.set_bc(f_unit, self.bcs)

    def _points(self):
        """The control functional c(u) = sum w u_comp (node nearest each control point)
        as the vector cvec, the probes' nodes, and the reaction group's dofs."""
        import dolfinx
        p = self.p
        dofx = self.compat.dof_coordinates(self.V)

        def nearest_block(x, y):
            k = int(np.argmin(np.hypot(dofx[:, 0] - x, dofx[:, 1] - y)))
            return k, float(np.hypot(dofx[k, 0] - x, dofx[k, 1] - y))
        self.cvec = np.zeros(len(self.u.x.array))
        for cp in p.control:
            k, dist = nearest_block(cp.x, cp.y)
            if dist > 0.5 * self.h_cell.max():
                raise FemInputError(f"loads.lever.control: point ({cp.x}, {cp.y}) is not near a mesh node")
            self.cvec[k * self.bs + cp.component] += cp.weight
        self.probe_idx = [nearest_block(pr.x, pr.y)[0] for pr in p.probes]
        self.reaction_dofs = None
        if p.reaction_group is not None:
            tag = _group_tag(self.groups, p.reaction_group, "reaction group")
            facets = self.ft.indices[self.ft.values == tag]
            self.reaction_dofs = np.asarray(dolfinx.fem.locate_dofs_topological(
                self.V.sub(p.reaction_component), self.tdim - 1, facets)).reshape(-1)

    def _displacement_solver(self):
        compat = self.compat
        self.A = compat.create_matrix(self.forms["Ju"])
        self.b = self.uvec.duplicate()
        self.x1, self.x2 = self.uvec.duplicate(), self.uvec.duplicate()
        self.ksp_u = _lu(self.comm, self.A, "pf_u_")
        self.force = 0.0  # the lever force F (control runs)
        self.linear_u = self.p.split in ("none", "rankine")

    def _damage_solver(self):
        """SNES on d: VI Newton for bounds, a single linear solve for history."""
        from petsc4py import PETSc
        compat, forms = self.compat, self.forms
        self.dvec = dvec = compat.petsc_vec(self.d)
        self.Ad = compat.create_matrix(forms["Jd"])
        self.bd = dvec.duplicate()
        self.snes = snes = PETSc.SNES().create(self.comm)
        snes.setOptionsPrefix("pf_d_")

        def Fd_cb(snes_, x, out):
            x.copy(dvec)
            dvec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
            compat.assemble_vector(out, forms["Fd"])

        def Jd_cb(snes_, x, Jm, Pm):
            compat.assemble_matrix(Jm, forms["Jd"], [])

        snes.setFunction(Fd_cb, self.bd)
        snes.setJacobian(Jd_cb, self.Ad)
        self.lb, self.ub = dvec.duplicate(), dvec.duplicate()
        self.lb.set(0.0)
        self.ub.set(1.0)
        if self.p.irreversibility == "bounds":
            snes.setType("vinewtonrsls")
            snes.setVariableBounds(self.lb, self.ub)
            snes.setTolerances(rtol=1e-9, atol=1e-10, max_it=50)
        else:
            snes.setType("ksponly")
        snes.getKSP().setType("preonly")
        snes.getKSP().getPC().setType("lu")
        if PETSc.Sys.hasExternalPackage("mumps"):
            snes.getKSP().getPC().setFactorSolverType("mumps")
        snes.setFromOptions()
        self.dwork = dvec.duplicate()

    def _outputs(self):
        p, nsteps = self.p, len(self.p.targets)
        self.out = {k: np.zeros(nsteps) for k in ("force", "control", "load_point", "elastic", "surface", "work",
                                                  "sweeps", "dmax")}
        self.probes = {pr.name: {"x": pr.x, "y": pr.y, "ux": np.zeros(nsteps), "uy": np.zeros(nsteps)}
                       for pr in p.probes}
        self.first_step = np.full(len(self.d.x.array), -1, dtype=np.int64)
        self.d_prev = self.d.x.array.copy()
        self.unconverged = 0
        self.field_files, self.xdmf = [], None
        if p.fields_dir:
            from pathlib import Path
            path = Path(p.fields_dir) / "phase_field.xdmf"
            self.xdmf = self.compat.xdmf_file(self.comm, path)
            self.xdmf.write_mesh(self.msh)
            self.field_files.append(path)
            self.d.name, self.u.name = "d", "u"
        self.work, self.F_prev, self.lp_prev = 0.0, 0.0, 0.0
        self.target_prev, self.cuts = 0.0, 0

    # -- one load step ------------------------------------------------------------------------

    def solve_u(self, target):
        """Newton on u (and F for control runs). Returns the number of iterations
        (negative: not converged in 50)."""
        p, compat, u = self.p, self.compat, self.u
        b, A, ksp_u, nloc, cvec = self.b, self.A, self.ksp_u, self.nloc, self.cvec
        if not p.control:
            self.apply_bc_values(target)
        u.x.scatter_forward()
        for it in range(1, 51):
            compat.assemble_vector(b, self.forms["Fu"])
            if p.control:
                b.axpy(-self.force, self.f_unit)
            compat.set_bc(b, self.bcs)
            b.scale(-1.0)
            compat.assemble_matrix(A, self.forms["Ju"], self.bcs)
            ksp_u.setOperators(A)
            ksp_u.solve(b, self.x1)
            step = self.x1.array_r[:nloc].copy()
            if p.control:
                ksp_u.solve(self.f_unit, self.x2)
                s2 = self.x2.array_r[:nloc]
                cu = float(cvec[:nloc] @ u.x.array[:nloc])
                c1, c2 = float(cvec[:nloc] @ step), float(cvec[:nloc] @ s2)
                if c2 == 0.0:
                    raise FemInputError("loads.lever.control: the control variable does not respond to the lever force")
                dF = (target - cu - c1) / c2
                step = step + dF * s2
                self.force += dF
            u.x.array[:nloc] += step
            u.x.scatter_forward()
            if self.linear_u:  # no split in the stress: the problem at fixed d is linear, one step is exact
                return it
            un = np.linalg.norm(u.x.array[:nloc])
            if np.linalg.norm(step) <= 1e-9 * max(un, 1e-300):
                return it
        return -it

    def solve_d(self):
        d, dvec, dwork = self.d, self.dvec, self.dwork
        dvec.copy(dwork)
        self.snes.solve(None, dwork)
        reason = self.snes.getConvergedReason()
        if reason < 0:
            return reason
        dwork.copy(dvec)
        d.x.scatter_forward()
        if self.p.irreversibility == "history":  # the linear solution can overshoot round-off bounds
            np.clip(d.x.array, 0.0, 1.0, out=d.x.array)
        return reason

    def update_history(self):
        vals = self.compat.eval_expression(self.psi_expr, self.msh, self.cells)[:, 0]
        self.H.x.array[self.w0_dofs] = np.maximum(self.H.x.array[self.w0_dofs], vals)

    def advance(self, n, target):
        """Load step n, from the last converged state to ``target``. A (sub)step whose
        alternate minimisation does not converge in max_sweeps is undone and bisected,
        at most max_cuts times (the smallest substep is the step / 2**max_cuts); the
        external work is summed over the substeps. Returns (sweeps, converged, substeps)."""
        p = self.p
        start = self.target_prev
        todo = [(target, 0)]  # targets still to reach, the next last, with their bisection depth
        total, substeps, all_converged = 0, 0, True
        while todo:
            goal, depth = todo[-1]
            saved = self._state() if depth < p.max_cuts else None
            sweeps, converged = self.load_step(n, goal)
            total += sweeps
            if not converged and saved is not None:
                self._restore(saved)
                mid = 0.5 * (start + goal)
                todo[-1] = (goal, depth + 1)
                todo.append((mid, depth + 1))
                self.cuts += 1
                continue
            if not converged:
                self.unconverged += 1
                all_converged = False
            self._book_work(goal)
            self._commit(n)
            start, substeps = goal, substeps + 1
            todo.pop()
        self.target_prev = target
        return total, all_converged, substeps

    def _state(self):
        """What a load step changes, to undo it (the bounds are reset from d_prev each sweep)."""
        return self.u.x.array.copy(), self.d.x.array.copy(), self.H.x.array.copy(), self.force

    def _restore(self, state):
        u, d, H, self.force = state
        self.u.x.array[:] = u
        self.d.x.array[:] = d
        self.H.x.array[:] = H
        self.u.x.scatter_forward()
        self.d.x.scatter_forward()

    def _book_work(self, target):
        """External work of the substep just converged (trapezoid in force and load point)."""
        self.step_output = self._force_and_load_point(target)  # the last substep's is record()'s
        F, lp, _ = self.step_output
        self.work += 0.5 * (F + self.F_prev) * (lp - self.lp_prev)
        self.F_prev, self.lp_prev = F, lp

    def _commit(self, n):
        """The converged (sub)step is the new lower bound of d; nodes that reached the ridge
        are stamped with the scene step n."""
        d = self.d.x.array
        self.d_prev = d.copy()
        newly = (self.first_step < 0) & (d >= RIDGE)
        self.first_step[newly] = n

    def load_step(self, n, target):
        """Alternate minimisation at one target: u at fixed d, then d at fixed u, until
        the largest change of d in a sweep is below tol after at least two sweeps (or
        max_sweeps); then u consistent with the final d. Returns (sweeps, converged)."""
        p, d = self.p, self.d
        sweeps, converged = 0, False
        while sweeps < p.max_sweeps:
            sweeps += 1
            if self.solve_u(target) < 0:
                raise _diverged(f"the displacement Newton did not converge in 50 iterations at step {n} "
                                f"(target {target:g}, sweep {sweeps})", n, target)
            if p.irreversibility == "history":
                self.update_history()
            else:  # irreversibility: d >= d of the last converged step
                self.lb.array[:] = self.d_prev[:len(self.lb.array)]
            old = d.x.array.copy()
            reason = self.solve_d()
            if reason < 0:
                raise _diverged(f"the damage solver (SNES {self.snes.getType()}) failed with reason {reason} at "
                                f"step {n} (target {target:g}, sweep {sweeps})", n, target)
            change = float(np.max(np.abs(d.x.array - old))) if len(old) else 0.0
            if sweeps >= 2 and change < p.tol:
                converged = True
                break
        self.solve_u(target)  # u consistent with the final d
        return sweeps, converged

    def _force_and_load_point(self, target):
        """(F, load-point displacement, control value): the lever force and the lever's
        displacement and control (control runs), or the reaction and the load parameter."""
        nloc, u = self.nloc, self.u
        if self.p.control:
            control = float(self.cvec[:nloc] @ u.x.array[:nloc])
            return self.force, float(self.f_unit.array_r[:nloc] @ u.x.array[:nloc]), control
        self.compat.assemble_vector(self.b, self.forms["Fu"])
        F = float(np.sum(self.b.array_r[self.reaction_dofs])) if self.reaction_dofs is not None else 0.0
        return F, target, target

    def record(self, n, target, sweeps):
        """Outputs of step n: force, works, energies, probes, fields."""
        p, out, compat, u = self.p, self.out, self.compat, self.u
        F, lp, out["control"][n] = self.step_output  # booked by advance() at the step's target
        out["force"][n], out["load_point"][n] = F, lp
        out["work"][n] = self.work  # summed over the substeps by advance()
        out["elastic"][n] = compat.assemble_scalar(self.forms["el"], self.comm)
        out["surface"][n] = compat.assemble_scalar(self.forms["surf"], self.comm)
        out["sweeps"][n] = sweeps
        out["dmax"][n] = float(self.d.x.array.max())
        for pr, k in zip(p.probes, self.probe_idx):
            self.probes[pr.name]["ux"][n] = u.x.array[k * self.bs]
            self.probes[pr.name]["uy"][n] = u.x.array[k * self.bs + 1]
        nsteps = len(p.targets)
        if self.xdmf is not None and (n == 0 or n == nsteps - 1 or (p.field_every and n % p.field_every == 0)):
            self.xdmf.write_function(self.d, float(n))
            self.xdmf.write_function(u, float(n))

    def result(self, timings) -> PhaseFieldResult:
        p, compat, out, d = self.p, self.compat, self.out, self.d
        if self.xdmf is not None:
            self.xdmf.close()
        dnode_x = compat.dof_coordinates(self.Vd)
        on = self.first_step >= 0
        ridge = {"x": dnode_x[on, 0], "y": dnode_x[on, 1], "step": self.first_step[on],
                 "t": np.asarray(p.targets, float)[self.first_step[on]]}
        # element size on the ridge: cells with a ridge node
        c2v = compat.cell_dofs(self.Vd.dofmap)[:self.ncells]
        on_cells = on[c2v].any(axis=1)
        h_ridge = float(np.mean(self.edges[on_cells])) if on_cells.any() else float("nan")
        notes = []
        if self.unconverged:
            notes.append(f"{self.unconverged} (sub)step(s) reached max_sweeps = {p.max_sweeps} after {p.max_cuts} "
                         f"bisection(s) before the damage change "
                         f"fell below tol = {p.tol:g}")
        return PhaseFieldResult(
            targets=np.asarray(p.targets, float), force=out["force"], control=out["control"],
            load_point=out["load_point"], elastic=out["elastic"], surface=out["surface"],
            external_work=out["work"], sweeps=out["sweeps"], unconverged_steps=self.unconverged, cuts=self.cuts,
            probes=self.probes, ridge=ridge, d_max=out["dmax"], d_nodes=np.column_stack([dnode_x, d.x.array]),
            triangles=np.asarray(c2v, dtype=np.int64), num_cells=int(self.ncells),
            num_dofs=int(len(self.u.x.array) + len(d.x.array)), h_min_band=self.h_min_band, h_ridge=h_ridge,
            field_files=tuple(self.field_files), timings=timings, versions=compat.versions(), notes=notes)


def _facet_points(Vd, facets, compat):
    """Coordinates of the P1 nodes on the given facets."""
    import dolfinx
    if len(facets) == 0:
        return np.zeros((0, 2))
    dofs = dolfinx.fem.locate_dofs_topological(Vd, Vd.mesh.topology.dim - 1, np.asarray(facets, dtype=np.int32))
    return compat.dof_coordinates(Vd)[np.asarray(dofs).reshape(-1)]


def _diverged(msg, step, target):
    err = FemDivergenceError(msg + "; reduce the load increment (fem.steps) or coarsen tol",
                             time=float(target), step=int(step), residual=float("nan"),
                             load_factor=float(target), last_converged_time=float(target))
    return err

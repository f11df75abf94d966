"""Scenes: the scene TOML file (README, "Scene format"), loaded into frozen, validated objects.

A scene is data. `load_scene(name_or_path, overrides)` reads the TOML, applies
`--set key.path=value` overrides to the raw table, then builds the frozen dataclasses
below field by field; every wrong key, wrong type or nonsense value raises `InputError`
naming its key path (`material.nu: must be in (-1, 0.5), got 0.5`). The geometry checks
(the `.geo` exists, named groups exist, probes lie inside the body) follow in
`validate_geometry`, which needs gmsh and is run by `load_scene` unless asked not to.

The solvers never see this module: `compare.runners` translates a Scene into the plain
inputs of `dem` and `fem_ref`. `Scene.raw` keeps the resolved TOML table only so that a
scene can be re-derived with overrides (`scene.with_(material__E=40e6)`) and written into
meta.json; code reads the typed fields.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

from fem_ref.materials import MODELS as MATERIAL_MODELS

from .errors import InputError
from .expressions import Expr, ExpressionError, parse_expression

PACKAGE_DIR = Path(__file__).resolve().parent
SCENES_DIR = PACKAGE_DIR / "scenes"
MESHES_DIR = PACKAGE_DIR.parent / "meshes"
GRAVITY = 9.81  # m/s^2, the value the thesis divides unit weights by


# ---------------------------------------------------------------------------------------
# Field declarations: each dataclass field carries its check in metadata.

def _field(default=dataclasses.MISSING, *, check=None, doc="", factory=dataclasses.MISSING):
    meta = {"check": check, "doc": doc}
    if factory is not dataclasses.MISSING:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


def positive(v, path):
    if not v > 0:
        raise InputError(f"{path}: must be > 0, got {v}")


def nonnegative(v, path):
    if not v >= 0:
        raise InputError(f"{path}: must be >= 0, got {v}")


def choices(*allowed, removed=None):
    """One of `allowed`; `removed` maps names that were once accepted to why they are not."""
    removed = dict(removed or {})

    def check(v, path):
        if v in removed:
            raise InputError(f"{path}: {v!r} is no longer offered: {removed[v]}")
        if v not in allowed:
            raise InputError(f"{path}: must be one of {', '.join(map(repr, allowed))}, got {v!r}")
    check.allowed = allowed
    return check


def open_interval(lo, hi):
    def check(v, path):
        if not lo < v < hi:
            raise InputError(f"{path}: must be in ({lo}, {hi}), got {v}")
    return check


def closed_interval(lo, hi):
    def check(v, path):
        if not lo <= v <= hi:
            raise InputError(f"{path}: must be in [{lo}, {hi}], got {v}")
    return check


def length(n):
    def check(v, path):
        if len(v) != n:
            raise InputError(f"{path}: must have {n} entries, got {len(v)}")
    return check


# ---------------------------------------------------------------------------------------
# The scene model.

@dataclass(frozen=True, kw_only=True)
class GeometrySpec:
    """The `.geo` file (resolved to an absolute path) and its DefineConstant overrides."""

    file: Path
    parameters: typing.Mapping[str, float] = _field(factory=dict)


@dataclass(frozen=True, kw_only=True)
class Material:
    """Continuum material. SI units: E [Pa], density [kg/m^3], stresses [Pa], Gf [J/m^2]."""

    model: str = _field("hencky", check=choices(*MATERIAL_MODELS))
    E: float = _field(check=positive)
    nu: float = _field(0.0, check=open_interval(-1.0, 0.5))
    density: float | None = _field(None, check=positive, doc="kg/m^3; or unit_weight")
    unit_weight: float | None = _field(None, check=positive, doc="N/m^3, divided by g")
    yield_stress: float | None = _field(None, check=positive, doc="j2 only")
    hardening: float = _field(0.0, check=nonnegative)
    tensile_strength: float = _field(0.0, check=nonnegative, doc="DEM bond fracture; 0 = none")
    fracture_energy: float = _field(0.0, check=nonnegative, doc="Gf [J/m^2]")

    @property
    def rho(self) -> float:
        """Mass density [kg/m^3]."""
        return self.density if self.density is not None else self.unit_weight / GRAVITY

    @property
    def plane_strain_modulus(self) -> float:
        """E' = E / (1 - nu^2), the bending modulus of a plane-strain beam [Pa]."""
        return self.E / (1.0 - self.nu ** 2)


@dataclass(frozen=True, kw_only=True)
class Support:
    """Dirichlet support on a physical group: fixed components among x, y (and rot for DEM)."""

    group: str
    fix: tuple[str, ...] = _field(("x", "y"), check=lambda v, p: _fixes(v, p))


@dataclass(frozen=True, kw_only=True)
class PointLoad:
    """A total force [N] (per metre of thickness) on a group or at a point; components are Expr of t."""

    force: tuple[Expr, ...] = _field(check=length(2))
    group: str | None = None
    at: tuple[float, ...] | None = _field(None, check=length(2))


@dataclass(frozen=True, kw_only=True)
class ControlPoint:
    """A term of the lever's control variable: weight x mean downward displacement [m] of
    the discs near `group` (or of the disc nearest `at`)."""

    weight: float
    group: str | None = None
    at: tuple[float, ...] | None = _field(None, check=length(2))


@dataclass(frozen=True, kw_only=True)
class Lever:
    """DEM displacement control through a loading beam (dem.control): group g carries
    w_g = weights / sum(weights) of the lever force F = stiffness (c_p(t) - c), c_p moving
    down at `rate` [m/s] (reached after `ramp` [s]). The control variable c [m] is the
    lever's displacement sum_g w_g d_g (d_g the mean downward displacement of group g's
    discs; `stiffness` [N/m] is then a machine spring), or sum of `control` terms (e.g.
    +1 / -1 on the two notch lips: crack-mouth sliding control), through a first-order lag
    of time constant `lag` [s]."""

    groups: tuple[str, ...] = _field(check=lambda v, p: positive(len(v), p))
    weights: tuple[float, ...] = _field(check=lambda v, p: all(positive(w, p) is None for w in v))
    rate: float = _field(check=positive)
    stiffness: float = _field(check=positive)
    ramp: float = _field(0.0, check=nonnegative)
    control: tuple[ControlPoint, ...] = ()
    lag: float = _field(0.0, check=nonnegative, doc="s; the servo's first-order lag (bandwidth)")
    platen_stiffness: float = _field(0.0, check=nonnegative,
                                     doc="N/m; ties each loaded disc to its group's mean displacement (a stiff platen)")


@dataclass(frozen=True, kw_only=True)
class Loads:
    gravity: tuple[float, ...] = _field((0.0, 0.0), check=length(2))
    ramp: float = _field(0.0, check=nonnegative, doc="s; 0 = sudden")
    point: tuple[PointLoad, ...] = ()
    lever: Lever | None = _field(None, doc="DEM only: displacement control through a loading beam")


@dataclass(frozen=True, kw_only=True)
class Time:
    end: float = _field(check=positive)
    output_every: float = _field(check=positive)
    snapshot_every: float | None = _field(None, check=positive, doc="field output interval; default end/10")


@dataclass(frozen=True, kw_only=True)
class Probe:
    name: str
    at: tuple[float, ...] | None = _field(None, check=length(2))
    particle: int | None = _field(None, check=nonnegative)
    quantities: tuple[str, ...] = ("ux", "uy", "sxx", "syy", "sxy")


@dataclass(frozen=True, kw_only=True)
class PrescribedDisplacement:
    """Phase-field runs: u[component] on a group grows linearly from 0 to `value` [m] at time.end."""

    group: str
    component: str = _field("y", check=choices("x", "y"))
    value: float = 0.0


@dataclass(frozen=True, kw_only=True)
class FemSettings:
    mesh_size: float = _field(0.05, check=positive)
    degree: int = _field(2, check=closed_interval(1, 3))
    cell: str = _field("quadrilateral", check=choices("quadrilateral", "triangle"))
    dt: float = _field(1e-3, check=positive)
    scheme: str = _field("newmark", check=choices("newmark", "static"))
    steps: int = _field(10, check=positive)
    rayleigh: tuple[float, ...] = _field((0.0, 0.0), check=length(2), doc="(alpha_m [1/s], beta_k [s])")
    petsc_options: typing.Mapping[str, str] = _field(factory=dict)
    # phase-field fracture (fem_ref.phasefield, docs/phase-field.md)
    fracture: str = _field("none", check=choices("none", "phase-field"))
    phase_field_model: str = _field("AT1", check=choices("AT1", "AT2"))
    phase_field_split: str = _field("amor", check=choices("amor", "miehe", "rankine", "none"))
    phase_field_irreversibility: str | None = _field(None, check=choices("history", "bounds"),
                                                     doc="default: bounds for AT1, history for AT2")
    phase_field_length: float | None = _field(None, check=positive,
                                              doc="m; default from material.tensile_strength")
    phase_field_tol: float = _field(1e-4, check=positive, doc="largest nodal change of d in a converged sweep")
    phase_field_max_sweeps: int = _field(500, check=closed_interval(2, 100000),
                                         doc="sweeps before a load step is bisected (or, after the last cut, "
                                             "counted unconverged)")
    phase_field_max_cuts: int = _field(0, check=closed_interval(0, 10),
                                       doc="bisections of a load step that does not converge")
    displacements: tuple[PrescribedDisplacement, ...] = ()


@dataclass(frozen=True, kw_only=True)
class StiffRegion:
    """A second material in a bonded DEM body: bonds whose midpoint lies in `box`
    [xmin, ymin, xmax, ymax] (m) have their stiffness (kn, ks) scaled by `stiffness_factor`
    (the region's E over the scene's E; same nu and density). DEM only: the FEM reference
    has one material per scene."""

    box: tuple[float, ...] = _field(check=length(4))
    stiffness_factor: float = _field(check=positive)


@dataclass(frozen=True, kw_only=True)
class DemSettings:
    radius: float = _field(0.0144, check=positive)
    packing: str = _field("hexagonal", check=choices("hexagonal", "square", "mesh"))
    lattice_angle: float = _field(0.0, doc="degrees; rotates the lattice to expose lattice bias")
    fit: str = _field("spacing", check=choices("spacing", "nodes"),
                      doc="lattice fit to the body: keep R, stretch the spacing (the thesis's counts), or "
                          "a regular lattice with discs on the two x faces (supports there hold discs on the face)")
    radii: tuple[float, ...] = _field((), doc="graded radii for packing = mesh, coarse to fine")
    bond_model: str = _field("griffiths-mustoe", check=choices(
        "griffiths-mustoe", "none",
        removed={"tavarez-plesha": "in plane strain its calibration is griffiths-mustoe's exactly; "
                                   "use 'griffiths-mustoe'"}),
        doc="bonded bodies: griffiths-mustoe; 'none' only for granular scenes")
    ks: float | None = _field(None, check=nonnegative, doc="N/m; overrides the bond model's transverse stiffness")
    contact: str = _field("hooke", check=lambda v, p: _contact_law(v, p),
                          doc="the normal contact law of granular scenes (dem.contact_models: hooke, hertz, ...)")
    dt: float | None = _field(None, check=positive)
    dt_factor: float | None = _field(None, check=lambda v, p: _dt_factor(v, p),
                                     doc="fraction of the critical step, in (0, 1]; above 1 use dem.dt with --unsafe")
    damping: float = _field(0.0, check=closed_interval(0.0, 1.0))
    elastic_platens: float = _field(0.0, check=nonnegative,
                                    doc="m; bonds within this distance of a loaded group never fracture (steel platens)")
    fracture_criterion: str = _field("strain", check=choices("strain", "stress"),
                                     doc="bond initiation on its axial strain, or on the adjacent triangles' normal stress (dem.fracture)")
    elastic_supports: float = _field(0.0, check=nonnegative,
                                     doc="m; bonds within this distance of a support group never fracture")
    local_damping: float = _field(0.0, check=closed_interval(0.0, 0.99),
                                  doc="Cundall's local damping coefficient alpha, on each disc's total unbalanced force (dem.leapfrog): quasi-static runs")
    plasticity: str = _field("none", check=choices("none", "reduced-stiffness", "reduced-stiffness-thesis", "permanent-set"))
    stress_model: str = _field("neo_hookean", check=choices("neo_hookean", "hencky"))
    stress_recovery: str = _field("patch", check=choices("patch", "nodal", "triangle", "lucy", "gaussian"),
                                  doc="stress at probes, grid and fields: node values by a patch fit of F (patch) or "
                                      "the area-weighted triangle average (nodal), interpolated linearly; the "
                                      "containing triangle's constant value (triangle: the thesis); or the bond forces "
                                      "coarse-grained with a Lucy or Gaussian kernel (dem.stress.CoarseGraining)")
    cg_width: float | None = _field(None, check=positive,
                                    doc="x R: the coarse-graining kernel's width (lucy: support, default 6; gaussian: "
                                        "standard deviation, default 2)")
    threads: int | None = _field(None, check=positive,
                                 doc="threads of the DEM kernels (default: the machine's cores, dem.machine_threads; "
                                     "systems below dem.simulate's parallel_min_particles run serial)")
    fill: str = _field("lattice", check=choices("lattice", "random"),
                       doc="granular: how `count` discs are placed in a region (dense lattice bottom-up, or random)")
    regions: tuple[StiffRegion, ...] = _field((), doc="bonded bodies of two materials (StiffRegion)")
    self_contact: bool = _field(True, doc="bonded bodies: disc contact between discs not joined by an intact bond "
                                          "(folding, closed cracks); false reproduces runs without it")
    contact_friction: float = _field(0.0, check=nonnegative, doc="bonded bodies: Coulomb friction of that contact")


@dataclass(frozen=True, kw_only=True)
class ParticleClass:
    """A size class of a granular scene: placed by `count` in `region`, or at `positions`."""

    radius: float = _field(check=positive)
    count: int | None = _field(None, check=positive)
    region: object = None  # a physical surface name, or a box [xmin, ymin, xmax, ymax]
    positions: tuple[tuple[float, ...], ...] | None = None
    velocities: tuple[tuple[float, ...], ...] | None = None
    unit_weight: float | None = _field(None, check=positive, doc="N/m^3")
    density: float | None = _field(None, check=positive, doc="kg/m^3")
    restitution: float = _field(1.0, check=lambda v, p: _restitution(v, p))
    friction: float = _field(0.0, check=nonnegative)
    kn: float | None = _field(None, check=positive, doc="N/m; the normal spring of dem.contact = 'hooke'")
    kt: float | None = _field(None, check=nonnegative)
    youngs_modulus: float | None = _field(None, check=positive, doc="Pa; the discs' E for dem.contact = 'hertz'")
    poisson_ratio: float | None = _field(None, check=open_interval(-1.0, 0.5), doc="the discs' nu for 'hertz'")

    @property
    def plane_modulus(self) -> float | None:
        """E / (1 - nu^2) [Pa] of the discs (Hertz's line contact), or None."""
        if self.youngs_modulus is None:
            return None
        return self.youngs_modulus / (1.0 - (self.poisson_ratio or 0.0) ** 2)

    @property
    def rho(self) -> float:
        return self.density if self.density is not None else self.unit_weight / GRAVITY


@dataclass(frozen=True, kw_only=True)
class Walls:
    group: str = "walls"
    seed: int = 1
    velocity: tuple[float, ...] = _field((0.0, 0.0), check=length(2), doc="m/s, rigid translation")


@dataclass(frozen=True, kw_only=True)
class Reference:
    analytical: str | None = _field(None, check=choices(None, "sdof-cantilever-uniform", "sdof-cantilever-tip-sine",
                                                                  "modal-cantilever"))
    damping_ratio: float = _field(0.0, check=closed_interval(0.0, 1.0))


@dataclass(frozen=True, kw_only=True)
class Scene:
    """A validated scene. The README's "Scene format" and the field docstrings give the meaning of every key."""

    name: str
    description: str = ""
    geometry: GeometrySpec | None = None
    material: Material | None = None
    supports: tuple[Support, ...] = ()
    loads: Loads = _field(factory=Loads)
    time: Time = None  # required; checked in _build
    probes: tuple[Probe, ...] = ()
    fem: FemSettings = _field(factory=FemSettings)
    dem: DemSettings = _field(factory=DemSettings)
    reference: Reference = _field(factory=Reference)
    particles: tuple[ParticleClass, ...] = ()
    walls: Walls | None = None
    source: Path | None = _field(None, doc="the TOML file it came from")
    raw: typing.Mapping = _field(factory=dict, doc="resolved TOML table, for overrides and meta.json")

    @property
    def is_granular(self) -> bool:
        return bool(self.particles)

    def with_(self, **overrides) -> "Scene":
        """A new scene with keys overridden: `scene.with_(material__E=40e6, dem__radius=0.01)`."""
        raw = _thaw(self.raw)
        for key, value in overrides.items():
            _set_path(raw, key.replace("__", ".").split("."), value, key)
        return build_scene(raw, self.source, check_geometry=True)

    def to_dict(self) -> dict:
        """The resolved scene as plain TOML-able data (what meta.json records)."""
        return _thaw(self.raw)


# ---------------------------------------------------------------------------------------
# Building dataclasses from raw tables, with key paths in every error.

def _subset(values, allowed, path):
    for v in values:
        if v not in allowed:
            raise InputError(f"{path}: {v!r} is not one of {', '.join(allowed)}")


def _dt_factor(v, path):
    if not 0.0 < v <= 1.0:
        raise InputError(f"{path}: must be in (0, 1] (a fraction of the critical time step), got {v}; "
                         "a step above the limit needs dem.dt and --unsafe")


def _fixes(values, path):
    if not values:
        raise InputError(f"{path}: a support must fix at least one of x, y, rot (an empty list fixes nothing; "
                         "remove the support instead)")
    _subset(values, ("x", "y", "rot"), path)


def _normal_laws():
    """The normal contact laws dem offers (its registry, read when a scene names one)."""
    from dem.contact_models import NORMAL_MODELS

    return NORMAL_MODELS


def _contact_law(v, path):
    choices(*_normal_laws())(v, path)


def _check_law_coefficients(pc, law, where):
    """A particle class gives the coefficients of the scene's contact law and none that only
    other laws read (each law's coefficients are particle-class keys of the same names)."""
    laws = _normal_laws()
    own = {c.name: c for c in laws[law].coefficients}
    for c in own.values():
        if getattr(pc, c.name) is None:
            raise InputError(f"{where}.{c.name}: required with dem.contact = {law!r} ({c.doc}, {c.unit})")
    for other, model in laws.items():
        for c in model.coefficients:
            if c.name not in own and getattr(pc, c.name, None) is not None:
                given = " and ".join(own) or "no coefficient"
                raise InputError(f"{where}.{c.name}: used only with dem.contact = {other!r}; this scene's contact "
                                 f"is {law!r}, set by {given}")


def _restitution(v, path):
    if not 0.0 < v <= 1.0:
        raise InputError(f"{path}: must be in (0, 1], got {v}")


MAGNITUDE = 1e100   # scene numbers lie in 1/MAGNITUDE .. MAGNITUDE (or are 0)


def check_magnitude(value, path):
    """A number a run can compute with: 0, or a magnitude in 1e-100 .. 1e100, so that
    products of a few scene values (energies, stiffness x displacement^2) stay inside
    float64's range instead of overflowing to inf or underflowing to 0."""
    if value != 0 and not (1.0 / MAGNITUDE <= abs(value) <= MAGNITUDE):
        raise InputError(f"{path}: {value:g} is outside the magnitudes a run can compute with "
                         f"(1e-100 .. 1e100, or 0)")


def _coerce(value, tp, path):
    """Convert a TOML value to the annotated type `tp`, or raise InputError naming `path`."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        non_none = [a for a in args if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, non_none[0], path)
    if tp is object:
        return _freeze(value)
    if tp is Expr:
        try:
            return parse_expression(value)
        except ExpressionError as exc:
            raise InputError(f"{path}: {exc}") from None
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise InputError(f"{path}: expected a table, got {type(value).__name__}")
        return _build(tp, value, path)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise InputError(f"{path}: expected an array, got {type(value).__name__}")
        item_tp = args[0]
        return tuple(_coerce(v, item_tp, f"{path}[{i}]") for i, v in enumerate(value))
    if origin in (dict, typing.Mapping) or tp is typing.Mapping or origin is typing.Mapping or (
            origin is not None and getattr(origin, "__name__", "") == "Mapping"):
        if not isinstance(value, dict):
            raise InputError(f"{path}: expected a table, got {type(value).__name__}")
        val_tp = args[1] if len(args) == 2 else object
        return MappingProxyType({k: _coerce(v, val_tp, f"{path}.{k}") for k, v in value.items()})
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{path}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise InputError(f"{path}: must be finite, got {value}")
        check_magnitude(value, path)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise InputError(f"{path}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise InputError(f"{path}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise InputError(f"{path}: expected a string, got {value!r}")
        return value
    if tp is Path:
        if not isinstance(value, str):
            raise InputError(f"{path}: expected a file name, got {value!r}")
        return Path(value)
    raise TypeError(f"unsupported field type {tp} at {path}")  # a bug in this module, not user input


_HINTS: dict[type, dict] = {}


def _build(cls, table: dict, path: str):
    hints = _HINTS.setdefault(cls, typing.get_type_hints(cls))
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in ("source", "raw")}
    for key in table:
        if key not in fields:
            where = f"{path}.{key}" if path else key
            raise InputError(f"{where}: unknown key (allowed here: {', '.join(fields)})")
    kwargs = {}
    for name, f in fields.items():
        where = f"{path}.{name}" if path else name
        if name in table:
            value = _coerce(table[name], hints[name], where)
            check = f.metadata.get("check")
            if check is not None and value is not None:
                check(value, where)
            kwargs[name] = value
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise InputError(f"{where}: required key is missing")
    return cls(**kwargs)


def _freeze(value):
    if isinstance(value, dict):
        return MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


def _thaw(value):
    if isinstance(value, (dict, MappingProxyType)):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_thaw(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


# ---------------------------------------------------------------------------------------
# Overrides: --set key.path=value

def parse_override(text: str) -> tuple[list[str], object]:
    """'dem.radius=0.01' -> (['dem', 'radius'], 0.01). Values are TOML; bare words are strings."""
    if "=" not in text:
        raise InputError(f"--set {text}: expected key.path=value")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key:
        raise InputError(f"--set {text}: empty key")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key.split("."), parsed


def _set_path(raw: dict, keys: list[str], value, label: str):
    node = raw
    for i, key in enumerate(keys[:-1]):
        if isinstance(node, list):
            if not key.isdigit() or int(key) >= len(node):
                raise InputError(f"{label}: index {key} out of range")
            node = node[int(key)]
            continue
        if key not in node:
            node[key] = {}
        node = node[key]
        if not isinstance(node, (dict, list)):
            raise InputError(f"{label}: {'.'.join(keys[:i + 1])} is not a table")
    last = keys[-1]
    if isinstance(node, list):
        if not last.isdigit() or int(last) >= len(node):
            raise InputError(f"{label}: index {last} out of range")
        node[int(last)] = value
    else:
        node[last] = value


# ---------------------------------------------------------------------------------------
# Loading.

def builtin_scenes() -> dict[str, Path]:
    """Name -> TOML path of the scenes shipped with the package."""
    return {p.stem: p for p in sorted(SCENES_DIR.glob("*.toml"))}


def resolve_scene_path(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise InputError(f"{p}: scene file not found")
        return p.resolve()
    scenes = builtin_scenes()
    if str(name_or_path) not in scenes:
        raise InputError(f"{name_or_path}: no such scene file or built-in scene (try `femdem scenes`)")
    return scenes[str(name_or_path)]


def read_toml(path: Path) -> dict:
    """A scene or campaign file (compare.files.read_toml: UTF-8, TOML, errors name the file)."""
    from .files import read_toml as _read

    return _read(path, "TOML file")


def load_scene(name_or_path, overrides=(), check_geometry: bool = True) -> Scene:
    """Load a built-in scene by name or a TOML file by path, apply `key.path=value` overrides."""
    path = resolve_scene_path(name_or_path)
    raw = read_toml(path)
    given = set()
    for text in overrides:
        keys, value = parse_override(text) if isinstance(text, str) else text
        _set_path(raw, keys, value, f"--set {'.'.join(keys)}")
        given.add(tuple(keys))
    # a time step chosen on the command line replaces the file's choice of the other kind
    # (dem.dt or dem.dt_factor); both on the command line stays an error
    dem = raw.get("dem") if isinstance(raw.get("dem"), dict) else None
    for mine, other in ((("dem", "dt"), "dt_factor"), (("dem", "dt_factor"), "dt")):
        if dem is not None and mine in given and ("dem", other) not in given:
            dem.pop(other, None)
    return build_scene(raw, path, check_geometry=check_geometry)


def resolve_geo_file(file: str, scene_file: Path | None) -> Path:
    """A `.geo` path relative to the scene file, else to the package's meshes/ folder."""
    if Path(file).is_absolute():
        candidates = [Path(file)]
    else:
        candidates = ([scene_file.parent / file] if scene_file is not None else []) + \
            [MESHES_DIR.parent / file, MESHES_DIR / file]
    for c in candidates:
        if c.is_file():
            return c.resolve()
    raise InputError(f"geometry.file: {file}: file not found (looked beside the scene file and in {MESHES_DIR})")


def build_scene(raw: dict, source: Path | None = None, check_geometry: bool = True) -> Scene:
    raw = copy.deepcopy(raw)
    if "name" not in raw:
        raise InputError("name: required key is missing")
    if "time" not in raw:
        raise InputError("time: required table is missing")
    geometry_raw = raw.get("geometry")
    if geometry_raw is not None:
        if not isinstance(geometry_raw, dict) or "file" not in geometry_raw:
            raise InputError("geometry.file: required key is missing")
        if isinstance(geometry_raw["file"], str):
            geometry_raw["file"] = str(resolve_geo_file(geometry_raw["file"], source))
    scene = _build(Scene, raw, "")
    scene = dataclasses.replace(scene, source=source, raw=_freeze(raw))
    _check_consistency(scene)
    if check_geometry:
        validate_geometry(scene)
    return scene


def _check_consistency(s: Scene):
    """Rules that tie keys together (a single field's check cannot see the others)."""
    if s.time.output_every > s.time.end:
        raise InputError(f"time.output_every: {s.time.output_every} is longer than time.end {s.time.end}")
    if s.is_granular:
        if s.material is not None:
            raise InputError("material: a granular scene ([[particles]]) has no continuum material")
        for i, pc in enumerate(s.particles):
            where = f"particles[{i}]"
            if (pc.count is None) == (pc.positions is None):
                raise InputError(f"{where}: give either count (with region) or positions")
            if pc.count is not None and pc.region is None:
                raise InputError(f"{where}.region: required with count")
            if isinstance(pc.region, tuple) and (len(pc.region) != 4 or not (pc.region[0] < pc.region[2] and pc.region[1] < pc.region[3])):
                raise InputError(f"{where}.region: a box is [xmin, ymin, xmax, ymax] with xmin < xmax, ymin < ymax")
            if pc.positions is not None:
                for j, xy in enumerate(pc.positions):
                    if len(xy) != 2:
                        raise InputError(f"{where}.positions[{j}]: must be [x, y]")
                if pc.velocities is not None and len(pc.velocities) != len(pc.positions):
                    raise InputError(f"{where}.velocities: {len(pc.velocities)} entries for {len(pc.positions)} positions")
            if (pc.unit_weight is None) == (pc.density is None):
                raise InputError(f"{where}: give exactly one of unit_weight and density")
            _check_law_coefficients(pc, s.dem.contact, where)
        n = sum(pc.count or len(pc.positions) for pc in s.particles)
        for p in s.probes:
            if p.particle is None:
                raise InputError(f"probes.{p.name}: a granular probe follows a particle (particle = INDEX)")
            if p.particle >= n:
                raise InputError(f"probes.{p.name}.particle: {p.particle} >= number of particles {n}")
        return
    if s.material is None:
        raise InputError("material: required table is missing (or give [[particles]] for a granular scene)")
    m = s.material
    if (m.density is None) == (m.unit_weight is None):
        raise InputError("material: give exactly one of density and unit_weight")
    for key in MATERIAL_MODELS[m.model].requires:
        if getattr(m, key) is None:
            raise InputError(f"material.{key}: required for model {m.model}")
    if s.geometry is None:
        raise InputError("geometry: required table is missing")
    if s.dem.contact != "hooke":
        raise InputError(f"dem.contact: {s.dem.contact!r} is for granular scenes ([[particles]]); the contact "
                         "between the discs of a bonded body is a linear spring as stiff as its bonds")
    if s.dem.bond_model == "none":
        raise InputError("dem.bond_model: 'none' is for granular scenes ([[particles]]); a bonded body "
                         "needs 'griffiths-mustoe'")
    # nu > 0.25 is FEM-only: the DEM's lattice refuses it when a DEM run is built (dem.bonds)
    if (m.tensile_strength > 0) != (m.fracture_energy > 0):
        raise InputError("material.fracture_energy: fracture needs both tensile_strength and fracture_energy > 0")
    if s.dem.plasticity != "none" and m.yield_stress is None:
        raise InputError("material.yield_stress: required when dem.plasticity is set")
    if s.dem.dt is not None and s.dem.dt_factor is not None:
        raise InputError("dem.dt_factor: give dem.dt or dem.dt_factor, not both")
    names = [p.name for p in s.probes]
    for p in s.probes:
        if p.at is None:
            raise InputError(f"probes.{p.name}.at: required for a body probe")
        if names.count(p.name) > 1:
            raise InputError(f"probes.{p.name}: probe names must be unique")
        for q in p.quantities:
            if q not in ("ux", "uy", "sxx", "syy", "sxy", "eps_p"):
                raise InputError(f"probes.{p.name}.quantities: unknown quantity {q!r}")
    for i, pl in enumerate(s.loads.point):
        if (pl.group is None) == (pl.at is None):
            raise InputError(f"loads.point[{i}]: give either group or at")
        for k, f in enumerate(pl.force):
            _check_load_finite(f, s.time.end, f"loads.point[{i}].force[{k}]")
    if s.loads.lever is not None and len(s.loads.lever.weights) != len(s.loads.lever.groups):
        raise InputError("loads.lever.weights: one weight per group")
    for i, c in enumerate(s.loads.lever.control if s.loads.lever is not None else ()):
        if (c.group is None) == (c.at is None):
            raise InputError(f"loads.lever.control[{i}]: give either group or at")


LOAD_SAMPLES = 2001   # times at which a load expression must be finite: t = 0, end, and between


def _check_load_finite(expr: Expr, end: float, path: str):
    """A load that is not a finite number at some time of the run is bad input (the run
    would fail numerically with the user's formula as the cause): checked at t = 0, at
    the end and at LOAD_SAMPLES times in between."""
    import numpy as np

    times = np.linspace(0.0, end, LOAD_SAMPLES)
    with np.errstate(all="ignore"):
        try:
            values = expr.sample(times)
        except (ArithmeticError, ValueError) as exc:
            raise InputError(f"{path}: {expr.source!r} cannot be evaluated on [0, {end:g}] s: {exc}") from None
    bad = ~np.isfinite(values)
    if bad.any():
        t = float(times[np.argmax(bad)])
        raise InputError(f"{path}: {expr.source!r} is {values[np.argmax(bad)]} at t = {t:g} s (a load must be a "
                         "finite number throughout the run)")
    if np.abs(values).max() > MAGNITUDE:
        raise InputError(f"{path}: {expr.source!r} reaches {np.abs(values).max():.3g}, outside the magnitudes "
                         "a run can compute with (up to 1e100)")


def referenced_groups(s: Scene) -> list[tuple[str, str]]:
    """(key path, physical group name) of every named group of its .geo the scene uses."""
    wanted = [(f"supports[{i}].group", sup.group) for i, sup in enumerate(s.supports)]
    wanted += [(f"loads.point[{i}].group", pl.group) for i, pl in enumerate(s.loads.point) if pl.group]
    if s.loads.lever is not None:
        wanted += [(f"loads.lever.groups[{i}]", g) for i, g in enumerate(s.loads.lever.groups)]
        wanted += [(f"loads.lever.control[{i}].group", c.group) for i, c in enumerate(s.loads.lever.control) if c.group]
    wanted += [(f"fem.displacements[{i}].group", pd.group) for i, pd in enumerate(s.fem.displacements)]
    if s.walls is not None:
        wanted.append(("walls.group", s.walls.group))
    wanted += [(f"particles[{i}].region", pc.region) for i, pc in enumerate(s.particles) if isinstance(pc.region, str)]
    return wanted


def validate_geometry(s: Scene):
    """Check the scene against its .geo: groups exist, probes lie inside the body."""
    if s.geometry is None:
        return
    from . import geometry as geo  # gmsh is imported lazily there

    try:
        info = geo.describe(s.geometry.file, dict(s.geometry.parameters))
    except geo.GeometryError as exc:
        raise InputError(str(exc)) from None
    groups = info.groups
    for where, name in referenced_groups(s):
        if name not in groups:
            raise InputError(f"{where}: physical group {name!r} not in {s.geometry.file.name} "
                             f"(it has: {', '.join(sorted(groups))})")
    import numpy as np

    if not s.is_granular:
        if not info.polygons or abs(geo.polygon_area(info.polygons)) <= 1e-12 * info.size ** 2:
            raise InputError(f"geometry.file: {s.geometry.file.name} has no body of nonzero area "
                             f"(surface group {info.polygon_group or 'domain'!r})")
        points = [(f"probes.{p.name}.at", p.at) for p in s.probes]
        points += [(f"loads.point[{i}].at", pl.at) for i, pl in enumerate(s.loads.point) if pl.at is not None]
        if s.loads.lever is not None:
            points += [(f"loads.lever.control[{i}].at", c.at) for i, c in enumerate(s.loads.lever.control)
                       if c.at is not None]
        if points:
            pts = np.array([xy for _, xy in points], float).reshape(-1, 2)
            inside = geo.point_in_domain(info.polygons, pts, tolerance=1e-9 * info.size)
            for (where, xy), ok in zip(points, inside):
                if not ok:
                    raise InputError(f"{where}: {list(xy)} is outside the body of {s.geometry.file.name}")
    elif s.walls is not None:
        from .placement import check_positions

        check_positions(s, info)

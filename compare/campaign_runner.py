"""Campaigns: scenes x methods x parameter sweeps, cached, resumable, local or on Dask.

A campaign file (TOML):

    name = "quick"
    description = "..."
    [[study]]
    scene = "cantilever-gravity-linear"      # built-in name or path to a scene .toml
    methods = ["analytical", "fem", "dem"]
    reference = "fem:extrapolated"            # Richardson from the FEM sequence (the default with
                                              #   two or more fem runs), "analytical", "fem:finest"
                                              #   (smallest fem.mesh_size) or "none"
    probe = "A"                               # the headline probe and quantity of the
    quantity = "uy"                           #   error-against-CPU-time table
    stress_probe = "B"                        # the stress headline (sxx); default: the first other
                                              #   probe that records sxx
    set = { "time.end" = 1.0 }                # overrides for every run of the study
    [study.sweep]                             # lists; "fem.*" keys sweep fem runs only,
    "fem.mesh_size" = [0.17, 0.085]           #   "dem.*" keys dem runs only, others all runs
    "dem.radius" = [0.0288, 0.0144]
    "reference.analytical" = ["modal-cantilever", "sdof-cantilever-uniform"]   # analytical runs only

Every run lives in OUT/runs/<key>/, key = hash of (resolved scene, method, code version).
A run directory that exists there is finished (run directories are published atomically),
so a campaign that is killed and restarted redoes nothing it finished. `timing_repeats` N
runs each spec N times (into hidden siblings) and publishes the first with the minimum of
the N solve CPU times as `timing.solve_cpu` (all N in `timing.solve_cpu_repeats`): the
cost axis of a shared machine. Runs go to a process
pool (`workers`) or to a Dask cluster (`dask="tcp://host:8786"`, or a `distributed.Client`).
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputError, NumericalError
from .scene import PACKAGE_DIR, build_scene, load_scene, read_toml
from .scene import _set_path as set_path

CAMPAIGNS_DIR = PACKAGE_DIR / "campaigns"
METHODS = ("analytical", "fem", "dem", "lammps")
REFERENCES = ("fem:extrapolated", "analytical", "fem:finest", "none")


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: a resolved scene (raw table), a method, its cache key."""

    study: str
    scene_name: str
    method: str
    overrides: tuple[tuple[str, object], ...]
    raw: dict = field(compare=False, hash=False)
    source: str | None = None
    key: str = ""

    @property
    def label(self) -> str:
        ov = ", ".join(f"{k}={v}" for k, v in self.overrides)
        return f"{self.scene_name} [{self.method}]" + (f" {ov}" if ov else "")


@dataclass(frozen=True)
class Study:
    name: str
    scene: str
    methods: tuple[str, ...]
    reference: str
    probe: str | None
    quantity: str
    runs: tuple[RunSpec, ...]
    stress_probe: str | None = None


@dataclass(frozen=True)
class StabilitySpec:
    """A stability sweep (compare.stability) of one scene with one method."""

    scene_name: str
    method: str
    raw: dict = field(compare=False, hash=False)
    source: str | None = None
    key: str = ""

    @property
    def label(self) -> str:
        return f"stability {self.scene_name} [{self.method}]"


@dataclass(frozen=True)
class Campaign:
    name: str
    description: str
    studies: tuple[Study, ...]
    source: Path | None = None
    stability: tuple[StabilitySpec, ...] = ()

    @property
    def runs(self) -> list[RunSpec]:
        seen, out = set(), []
        for st in self.studies:
            for r in st.runs:
                if r.key not in seen:
                    seen.add(r.key)
                    out.append(r)
        return out


# What a run's numbers depend on: the solvers, the translation of scenes into their
# inputs, and the geometries. Reports, plots and norms are recomputed from run
# directories, so editing them must not invalidate the cache.
RESULT_SOURCES = ("dem", "fem_ref", "compare/runners", "compare/scene.py", "compare/geometry.py",
                  "compare/analytical.py", "compare/expressions.py", "compare/rundir.py")


def code_version() -> str:
    """Hash of the code that produces run results: a change there invalidates the cache."""
    h = hashlib.sha256()
    root = PACKAGE_DIR.parent
    files = []
    for src in RESULT_SOURCES:
        p = root / src
        files += sorted(p.rglob("*.py")) if p.is_dir() else [p]
    files += sorted((root / "meshes").glob("*.geo"))
    for p in files:
        h.update(p.relative_to(root).as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def run_key(raw: dict, method: str, version: str) -> str:
    blob = json.dumps({"scene": raw, "method": method, "code": version}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def builtin_campaigns() -> dict[str, Path]:
    return {p.stem: p for p in sorted(CAMPAIGNS_DIR.glob("*.toml"))}


def _applies(key: str, method: str) -> bool:
    """Whether a swept key varies the runs of `method`: fem.* and dem.* their own method,
    reference.* (which analytical solution) the analytical runs only, others every run."""
    head = key.split(".", 1)[0]
    if head in ("fem", "dem"):
        # lammps runs femdem's DEM model: it takes the dem.* keys (radius, packing, dt)
        return head == method or (head == "dem" and method == "lammps")
    if head == "reference":
        return method == "analytical"
    return True


def load_campaign(name_or_path) -> Campaign:
    """Parse and validate a campaign file; every run's scene is built (and so checked) here."""
    p = _campaign_path(name_or_path)
    raw = read_toml(p)
    _check_campaign_keys(raw, p)
    version = code_version()
    studies = [_load_study(st, f"study[{i}]", version) for i, st in enumerate(raw.get("study", []))]
    stability = [_load_stability(st, f"stability[{i}]", version) for i, st in enumerate(raw.get("stability", []))]
    return Campaign(name=raw.get("name", p.stem), description=raw.get("description", ""),
                    studies=tuple(studies), source=p, stability=tuple(stability))


def _campaign_path(name_or_path) -> Path:
    """The campaign file: a path, or the file of a built-in campaign's name."""
    p = Path(str(name_or_path))
    if p.suffix != ".toml" and not p.exists():
        camps = builtin_campaigns()
        if str(name_or_path) not in camps:
            raise InputError(f"{name_or_path}: no such campaign file or built-in campaign ({', '.join(camps)})")
        p = camps[str(name_or_path)]
    if not p.is_file():
        raise InputError(f"{p}: campaign file not found")
    return p


def _check_campaign_keys(raw: dict, p: Path) -> None:
    """The top level of campaign file `p`: known keys only, at least one study or stability sweep."""
    allowed = {"name", "description", "study", "stability"}
    for k in raw:
        if k not in allowed:
            raise InputError(f"{k}: unknown key in campaign {p.name} (allowed: {', '.join(sorted(allowed))})")
    if not raw.get("study") and not raw.get("stability"):
        raise InputError("study: a campaign needs at least one [[study]] or [[stability]]")


def _reject_unknown_keys(table: dict, known, where: str) -> None:
    for k in table:
        if k not in known:
            raise InputError(f"{where}.{k}: unknown key (allowed: {', '.join(sorted(known))})")


def _require_scene(table: dict, where: str) -> None:
    if "scene" not in table:
        raise InputError(f"{where}.scene: required key is missing")


def _base_scene(table: dict, where: str):
    """The scene a [[study]] or [[stability]] table names, before its overrides."""
    _require_scene(table, where)
    try:
        return load_scene(table["scene"], check_geometry=False)
    except InputError as exc:
        raise InputError(f"{where}.scene: {exc}") from None


STUDY_KEYS = {"scene", "methods", "reference", "probe", "quantity", "set", "sweep", "zip", "name", "stress_probe"}


def _load_study(st: dict, where: str, version: str) -> Study:
    """One [[study]] table, validated, with its runs (every run's scene built)."""
    _reject_unknown_keys(st, STUDY_KEYS, where)
    base = _base_scene(st, where)
    methods = _study_methods(st, where)
    reference, methods = _study_reference(st, base, methods, where)
    fixed, sweep, zipped = _study_tables(st, where)
    _check_geometry_keys(base, list(fixed) + list(sweep) + list(zipped), where)
    runs = _study_runs(st, base, methods, fixed, sweep, zipped, where, version)
    probe = _study_probe(st, base, where)
    stress_probe = _study_stress_probe(st, base, probe, where)
    quantity = _study_quantity(st, base, probe, where)
    return Study(name=st.get("name", base.name), scene=base.name, methods=methods,
                 reference=reference, probe=probe, quantity=quantity,
                 runs=tuple(runs), stress_probe=stress_probe)


def _study_methods(st: dict, where: str) -> tuple[str, ...]:
    methods = tuple(st.get("methods", ("fem", "dem")))
    for m in methods:
        if m not in METHODS:
            raise InputError(f"{where}.methods: unknown method {m!r} (allowed: {', '.join(METHODS)})")
    return methods


def _default_reference(st: dict, base, methods) -> str:
    """Richardson extrapolation when two or more FEM meshes of a solid are swept, else the
    analytical solution if the scene has one, else the finest FEM run."""
    n_fem = 1
    for k, v in list(st.get("sweep", {}).items()) + list(st.get("zip", {}).items()):
        if k.startswith("fem.") and isinstance(v, list):
            n_fem *= len(v)
    if "fem" in methods and n_fem >= 2 and not base.is_granular:
        return "fem:extrapolated"
    return "analytical" if base.reference.analytical else "fem:finest"


def _study_reference(st: dict, base, methods, where: str) -> tuple[str, tuple[str, ...]]:
    """The study's reference and its methods (an analytical reference adds the analytical run)."""
    reference = st.get("reference")
    if reference is None:
        reference = _default_reference(st, base, methods)
    if reference not in REFERENCES:
        raise InputError(f"{where}.reference: must be one of {', '.join(REFERENCES)}, got {reference!r}")
    if reference == "analytical" and base.reference.analytical is None:
        raise InputError(f"{where}.reference: scene {base.name} has no analytical solution")
    if reference == "analytical" and "analytical" not in methods:
        methods = methods + ("analytical",)
    if reference.startswith("fem:") and "fem" not in methods:
        raise InputError(f"{where}.reference: {reference!r} needs 'fem' among the methods")
    return reference, methods


def _study_tables(st: dict, where: str) -> tuple[dict, dict, dict]:
    """The study's [set], [sweep] and [zip] tables, checked."""
    fixed = st.get("set", {})
    if not isinstance(fixed, dict):
        raise InputError(f"{where}.set: expected a table of key.path = value")
    sweep = st.get("sweep", {})
    if not isinstance(sweep, dict):
        raise InputError(f"{where}.sweep: expected a table of key.path = [values]")
    for k, vals in sweep.items():
        if not isinstance(vals, list) or not vals:
            raise InputError(f"{where}.sweep.{k}: expected a non-empty list of values")
    # [study.zip]: lists that vary together (e.g. dem.radius with the dem.dt it needs)
    zipped = st.get("zip", {})
    if not isinstance(zipped, dict):
        raise InputError(f"{where}.zip: expected a table of key.path = [values]")
    lengths = {len(v) if isinstance(v, list) else -1 for v in zipped.values()}
    if zipped and (len(lengths) != 1 or min(lengths) < 1):
        raise InputError(f"{where}.zip: expected non-empty lists of one common length")
    return fixed, sweep, zipped


def _study_runs(st, base, methods, fixed, sweep, zipped, where, version) -> list[RunSpec]:
    """Every method's runs: the product of its swept keys times the rows of its zipped keys.
    The study's `set` keys apply by the same rule as the swept ones (fem.* to FEM runs only),
    so a DEM run's resolved scene, and its cache key, do not carry the FEM's settings."""
    runs = []
    for method in methods:
        keys = [k for k in sweep if _applies(k, method)]
        zkeys = [k for k in zipped if _applies(k, method)]
        zrows = list(zip(*(zipped[k] for k in zkeys))) if zkeys else [()]
        fixed_here = [(k, v) for k, v in fixed.items() if _applies(k, method)]
        for combo, zrow in itertools.product(itertools.product(*(sweep[k] for k in keys)), zrows):
            overrides = tuple(zip(keys, combo)) + tuple(zip(zkeys, zrow))
            scene = _derived_scene(base, fixed_here + list(overrides), where,
                                   f"{where} ({method}, {dict(overrides)})")
            resolved = scene.to_dict()
            runs.append(RunSpec(study=st.get("name", base.name), scene_name=scene.name, method=method,
                                overrides=overrides, raw=resolved, source=str(base.source),
                                key=run_key(resolved, method, version)))
    return runs


def _study_probe(st: dict, base, where: str) -> str | None:
    """The headline probe: the study's, or the scene's first."""
    probe = st.get("probe", base.probes[0].name if base.probes else None)
    if probe is not None and base.probes and probe not in {p.name for p in base.probes}:
        raise InputError(f"{where}.probe: scene {base.name} has no probe {probe!r}")
    return probe


def _study_stress_probe(st: dict, base, probe, where: str) -> str | None:
    """The stress headline probe: the study's, or the first probe other than `probe` that
    records sxx (`probe` itself if it is the only one)."""
    stress_probe = st.get("stress_probe")
    if stress_probe is None:
        with_sxx = [p.name for p in base.probes if p.at is not None and "sxx" in p.quantities]
        others = [n for n in with_sxx if n != probe]
        return others[0] if others else (with_sxx[0] if with_sxx else None)
    if stress_probe not in {p.name for p in base.probes}:
        raise InputError(f"{where}.stress_probe: scene {base.name} has no probe {stress_probe!r}")
    return stress_probe


def _study_quantity(st: dict, base, probe, where: str) -> str:
    quantity = st.get("quantity", "uy")
    written = _probe_quantities(base, probe)
    if quantity not in written:
        raise InputError(f"{where}.quantity: no run writes {quantity!r} for probe {probe!r} of scene "
                         f"{base.name} (its quantities: {', '.join(written)})")
    return quantity


def _load_stability(st: dict, where: str, version: str) -> StabilitySpec:
    """One [[stability]] table, validated, its scene built."""
    _reject_unknown_keys(st, ("scene", "method", "set"), where)
    _require_scene(st, where)
    method = st.get("method", "dem")
    if method not in ("dem", "fem"):
        raise InputError(f"{where}.method: must be 'dem' or 'fem', got {method!r}")
    base = _base_scene(st, where)
    scene = _derived_scene(base, list(st.get("set", {}).items()), f"{where}.set", where)
    resolved = scene.to_dict()
    return StabilitySpec(scene.name, method, resolved, str(base.source),
                         run_key(resolved, "stability-" + method, version))


def _probe_quantities(scene, probe) -> tuple[str, ...]:
    """What the runs write for `probe`: a body probe's quantities, a particle probe's
    position, displacement and velocity (compare.rundir's probe columns)."""
    if scene.is_granular:
        return ("x", "y", "ux", "uy", "vx", "vy")
    for p in scene.probes:
        if p.name == probe:
            return tuple(p.quantities)
    return ()


def _check_geometry_keys(base, keys, where: str):
    """A set/sweep/zip key geometry.parameters.NAME must name a DefineConstant of the
    scene's .geo (checked from the file's text, before any run)."""
    from . import geometry

    names = [k.split(".", 2)[2] for k in keys if k.startswith("geometry.parameters.") and k.count(".") >= 2]
    if not names or base.geometry is None:
        return
    known = geometry.read_constants(base.geometry.file)
    for name in names:
        if name not in known:
            raise InputError(f"{where}: geometry.parameters.{name}: {base.geometry.file.name} has no DefineConstant "
                             f"{name!r} (it has: {', '.join(known) or 'none'})")


def _derived_scene(base, items, where: str, label: str):
    """`base` re-read from its TOML with (key.path, value) overrides applied and validated."""
    table = read_toml(base.source)
    for k, v in items:
        set_path(table, k.split("."), v, f"{where}: {k}")
    try:
        return build_scene(table, base.source, check_geometry=False)
    except InputError as exc:
        raise InputError(f"{label}: {exc}") from None


# ---------------------------------------------------------------------------------------
# Execution.

def execute_run(raw: dict, source: str | None, method: str, out: str, repeats: int = 1) -> dict:
    """Run one spec into `out` (in a worker process), `repeats` times for its timing.
    Returns a small status record."""
    from . import runners
    from .rundir import read_run

    t0 = time.perf_counter()
    out_p = Path(out)
    if (out_p / "meta.json").is_file():
        meta = read_run(out_p).meta
        return {"out": out, "status": meta.get("status"), "cached": True, "wall": 0.0}
    try:
        scene = build_scene(raw, Path(source) if source else None, check_geometry=True)
        if repeats <= 1:
            runners.run(scene, method, out_p)
        else:
            _repeated_run(runners, scene, method, out_p, repeats)
        status, reason = "ok", None
    except NumericalError as exc:
        status, reason = "failed", str(exc)
    except InputError as exc:
        status, reason = "refused", str(exc)
    return {"out": out, "status": status, "reason": reason, "cached": False, "wall": time.perf_counter() - t0}


def _repeated_run(runners, scene, method: str, out_p: Path, repeats: int):
    """Run `repeats` times into hidden siblings; publish the first with the minimum CPU time
    (and every repeat's) in its timing. The results are identical; only the clock differs."""
    import shutil

    dirs = [out_p.parent / f".{out_p.name}.repeat{i}" for i in range(repeats)]
    cpus, walls = [], []
    try:
        for i, d in enumerate(dirs):
            shutil.rmtree(d, ignore_errors=True)
            try:
                runners.run(scene, method, d)
            except NumericalError:
                if i == 0:  # a failed run is published as it is (its repeats would fail too)
                    shutil.rmtree(out_p, ignore_errors=True)
                    d.rename(out_p)
                raise
            timing = json.loads((d / "meta.json").read_text()).get("timing", {})
            cpus.append(timing.get("solve_cpu"))
            walls.append(timing.get("solve"))
            if i > 0:
                shutil.rmtree(d, ignore_errors=True)
        meta_file = dirs[0] / "meta.json"
        meta = json.loads(meta_file.read_text())
        t = meta.setdefault("timing", {})
        known = [c for c in cpus if isinstance(c, (int, float))]
        if known:
            t["solve_cpu"] = min(known)
        t["solve_cpu_repeats"] = cpus
        t["solve_repeats"] = walls
        tmp = meta_file.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(meta, indent=1))
        tmp.replace(meta_file)
        shutil.rmtree(out_p, ignore_errors=True)
        dirs[0].rename(out_p)
    finally:
        for d in dirs:
            shutil.rmtree(d, ignore_errors=True)


def execute_stability(raw: dict, source: str | None, method: str, out: str) -> dict:
    """One stability sweep into `out` (stability.json marks it finished)."""
    from .stability import stability_sweep

    t0 = time.perf_counter()
    out_p = Path(out)
    if (out_p / "stability.json").is_file():
        return {"out": out, "status": "ok", "cached": True, "wall": 0.0}
    scene = build_scene(raw, Path(source) if source else None, check_geometry=True)
    tmp = out_p.parent / f".{out_p.name}.partial"
    import shutil
    shutil.rmtree(tmp, ignore_errors=True)
    stability_sweep(scene, method, tmp, progress=lambda *_: None)
    shutil.rmtree(out_p, ignore_errors=True)
    tmp.rename(out_p)
    return {"out": out, "status": "ok", "cached": False, "wall": time.perf_counter() - t0}


def run_campaign(campaign: Campaign, out, workers: int = 1, dask=None, progress=print,
                 timing_repeats: int = 1) -> dict:
    """Run every spec not already finished under OUT/runs, then write the report. Returns the summary.
    timing_repeats: runs of each spec whose minimum CPU time is its cost (the results are kept once)."""
    out = Path(out).resolve()
    (out / "runs").mkdir(parents=True, exist_ok=True)
    for st in campaign.stability:
        d = out / "stability" / st.key
        d.parent.mkdir(parents=True, exist_ok=True)
        cached = (d / "stability.json").is_file()
        rec = execute_stability(st.raw, st.source, st.method, str(d))
        wall = rec["wall"]
        progress(f"{st.label}: " + ("cached" if cached else f"done in {wall:.1f} s"))
    specs = campaign.runs
    todo = [s for s in specs if not (out / "runs" / s.key / "meta.json").is_file()]
    progress(f"campaign {campaign.name}: {len(specs)} runs, {len(specs) - len(todo)} cached, {len(todo)} to run")
    records = {}
    t0 = time.perf_counter()
    if todo:
        if dask is not None:
            records = _run_dask(todo, out, dask, progress, timing_repeats)
        else:
            records = _run_pool(todo, out, workers, progress, timing_repeats)
    from .report import write_report

    summary = write_report(campaign, out, records, wall=time.perf_counter() - t0)
    return summary


def _report_line(i, n, spec, rec):
    cached = " (cached)" if rec.get("cached") else ""
    why = f": {rec['reason']}" if rec.get("reason") else ""
    return f"[{i}/{n}] {spec.label}: {rec['status']} in {rec['wall']:.1f} s{cached}{why}"


def _worker_init(dem_threads: str):
    """A pool worker's environment: the DEM's default thread count (dem.threads)."""
    os.environ.setdefault("DEM_THREADS", dem_threads)


def _run_pool(todo, out, workers, progress, repeats=1):
    records = {}
    n = len(todo)
    if workers <= 1:
        for i, s in enumerate(todo, 1):
            rec = execute_run(s.raw, s.source, s.method, str(out / "runs" / s.key), repeats)
            records[s.key] = rec
            progress(_report_line(i, n, s, rec))
        return records
    import concurrent.futures as cf
    import multiprocessing as mp

    # spawn: gmsh and PETSc (and GNU OpenMP, the DEM's threads) do not survive fork in a
    # process that already initialised them. The workers share the cores: each DEM run gets
    # its share of them as its default thread count (a scene's dem.threads still wins).
    from dem.threads import cores

    share = str(max(1, cores() // workers))
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                initializer=_worker_init, initargs=(share,)) as pool:
        futs = {pool.submit(execute_run, s.raw, s.source, s.method, str(out / "runs" / s.key), repeats): s
                for s in todo}
        for i, f in enumerate(cf.as_completed(futs), 1):
            s = futs[f]
            rec = f.result()
            records[s.key] = rec
            progress(_report_line(i, n, s, rec))
    return records


def _run_dask(todo, out, dask, progress, repeats=1):
    from distributed import Client, as_completed

    client = dask if isinstance(dask, Client) else Client(dask)
    try:
        futs = {client.submit(execute_run, s.raw, s.source, s.method, str(out / "runs" / s.key), repeats,
                              key=f"femdem-{s.key}", pure=False): s for s in todo}
        records = {}
        for i, f in enumerate(as_completed(list(futs)), 1):
            s = futs[f]
            rec = f.result()
            records[s.key] = rec
            progress(_report_line(i, len(todo), s, rec))
        return records
    finally:
        if not isinstance(dask, Client):
            client.close()

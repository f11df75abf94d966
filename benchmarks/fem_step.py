"""FEM cost per step and per nonlinear iteration, and where it goes.

For each case (a built-in scene at a mesh size, run for a shortened end time) a fresh
process runs `fem_ref.solve` and reports the CPU seconds (time.process_time) and wall
seconds of the stepping loop per accepted step and per nonlinear iteration, split into

  jacobian  tangent assembly
  residual  residual assembly
  factor    LU factorisation (numeric, and symbolic where PETSc redoes it)
  solve     LU back-substitution
  other     every other assembly and linear solve of the stepping loop (load vectors,
            stress projection, energies, J2 history), at outputs mostly
  rest      everything else (Python, PETSc vector operations, probe evaluation)

The split's own clocks (two CPU-clock reads per timed call) and the Python preconditioner
cost CPU too, which lands in "rest"; so every case also runs plain (the solver's own LU,
only the loop's start and end read) and the last line of a case gives the rest without
the instrumentation: the plain run's CPU per step less the measured parts.

The stepping loop is timed from its first residual assembly to the end of `solve`
(set-up, mesh and JIT are not in it). The split is measured from outside the solver, so
it is the same for any revision: the assembly functions of fem_ref.compat are wrapped,
and the LU factorisation runs inside a PETSc "python" preconditioner that times its
set-up (the factorisation) and its application (the back-substitution) on the CPU clock.

`--baseline REV` runs a git worktree of REV (created under /tmp) in the same session,
alternating the two revisions case by case and repeat by repeat, and prints the ratio
baseline / this checkout of CPU and of wall seconds per step (median over repeats; the
machine is shared, so only ratios from one session mean anything). `--ranks 2` runs
every case under mpirun with two ranks (CPU seconds summed over the ranks).

`--campaign thesis` estimates the stepping time of a campaign's FEM runs instead: each run
for `--fraction` of its steps, CPU per step times its full number of steps.

usage: python benchmarks/fem_step.py [--cases cg-0.34 cg-0.17 cg-0.085 cg-0.0425 j2 notched]
                                     [--baseline main] [--repeats 3] [--ranks 1]
       python benchmarks/fem_step.py --campaign thesis [--fraction 0.2] [--baseline main]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
from _baseline import baseline_worktree  # noqa: E402

# name -> (scene, overrides, description)
CASES = {
    "cg-0.34": ("cantilever-gravity", ["fem.mesh_size=0.34", "time.end=0.3"], "cantilever-gravity h 0.34"),
    "cg-0.17": ("cantilever-gravity", ["fem.mesh_size=0.17", "time.end=0.3"], "cantilever-gravity h 0.17"),
    "cg-0.085": ("cantilever-gravity", ["fem.mesh_size=0.085", "time.end=0.3"], "cantilever-gravity h 0.085"),
    "cg-0.0425": ("cantilever-gravity", ["fem.mesh_size=0.0425", "time.end=0.3"], "cantilever-gravity h 0.0425"),
    "j2": ("clamped-beam-j2", ["time.end=0.3"], "clamped-beam-j2 h 0.05"),
    "notched": ("notched-beam", [], "notched-beam h 0.005 (static, 20 steps)"),
}
PARTS = ("jacobian", "residual", "factor", "solve", "other", "rest")


# -- the worker: one case, one revision, one process -------------------------------------------

class TimedLU:
    """PETSc python preconditioner: LU (the package the solver chose for its KSP) with its
    set-up and application timed on the CPU clock."""

    def __init__(self):
        self.inner = None

    def setUp(self, pc):
        from petsc4py import PETSc
        A, P = pc.getOperators()
        if self.inner is None:
            opts = PETSc.Options(pc.getOptionsPrefix())
            self.inner = PETSc.PC().create(pc.comm)
            self.inner.setType("lu")
            self.inner.setFactorSolverType(opts.getString("pc_factor_mat_solver_type", "petsc"))
            ordering = opts.getString("pc_factor_mat_ordering_type", "")
            if ordering:
                self.inner.setFactorOrdering(ordering)
        self.inner.setOperators(A, P)
        with _timer("factor"):
            self.inner.setUp()

    def apply(self, pc, x, y):
        with _timer("solve"):
            self.inner.apply(x, y)


_ACC = {p: 0.0 for p in PARTS}
_COUNT = {p: 0 for p in PARTS}
_STATE = {"start": None, "model": None}


class _timer:
    def __init__(self, part):
        self.part = part

    def __enter__(self):
        self.t = time.process_time()

    def __exit__(self, *exc):
        if _STATE["start"] is not None:
            _ACC[self.part] += time.process_time() - self.t
            _COUNT[self.part] += 1


def _install_hooks():
    import fem_ref.compat as compat
    import fem_ref.solver as S

    init = S._Model.__init__

    def model_init(self, *a, **k):
        init(self, *a, **k)
        _STATE["model"] = self
        ksp = self.proj_ksp

        class TimedKSP:  # the stress projection's solve counts as "other"
            def solve(self, b, x):
                with _timer("other"):
                    ksp.solve(b, x)
        self.proj_ksp = TimedKSP()
    S._Model.__init__ = model_init

    assemble_matrix, assemble_vector, assemble_scalar = (
        compat.assemble_matrix, compat.assemble_vector, compat.assemble_scalar)
    eval_expression = compat.eval_expression

    def am(A, a, bcs):
        m = _STATE["model"]
        with _timer("jacobian" if m is not None and a is m.J else "other"):
            assemble_matrix(A, a, bcs)

    def av(b, L):
        m = _STATE["model"]
        is_res = m is not None and L is m.R
        if is_res and _STATE["start"] is None:
            _STATE["start"] = (time.process_time(), time.perf_counter())
        with _timer("residual" if is_res else "other"):
            assemble_vector(b, L)

    def asc(form_, comm):
        with _timer("other"):
            return assemble_scalar(form_, comm)

    def ev(*a, **k):
        with _timer("other"):
            return eval_expression(*a, **k)
    compat.assemble_matrix, compat.assemble_vector, compat.assemble_scalar = am, av, asc
    compat.eval_expression = ev


def _install_start_hook():
    """Only the start of the stepping loop (the first residual assembly), for a plain run."""
    import fem_ref.compat as compat
    import fem_ref.solver as S

    init = S._Model.__init__

    def model_init(self, *a, **k):
        init(self, *a, **k)
        _STATE["model"] = self
    S._Model.__init__ = model_init
    assemble_vector = compat.assemble_vector

    def av(b, L):
        if _STATE["start"] is None and _STATE["model"] is not None and L is _STATE["model"].R:
            _STATE["start"] = (time.process_time(), time.perf_counter())
        assemble_vector(b, L)
    compat.assemble_vector = av


def worker(root, case, out, mode="timed"):
    sys.path.insert(0, root)
    os.chdir(root)
    import dataclasses
    from mpi4py import MPI
    from compare import geometry
    from compare.runners import fem as rf
    from compare.scene import load_scene
    import fem_ref
    import numpy as np

    scene_name, overrides = json.loads(case)
    scene = load_scene(scene_name, overrides)
    comm = MPI.COMM_WORLD
    msh = os.path.join(out + ".d", "mesh.msh")
    if comm.rank == 0:
        os.makedirs(out + ".d", exist_ok=True)
    data = geometry.mesh_geo(scene.geometry.file, dict(scene.geometry.parameters), size=scene.fem.mesh_size,
                             order=1, quad=scene.fem.cell == "quadrilateral", msh_path=msh if comm.rank == 0 else None)
    comm.barrier()
    compliance = rf.lever_compliance(scene, msh, dict(data.groups)) if scene.loads.lever is not None else None
    problem = rf.to_problem(scene, msh, dict(data.groups), lever_compliance=compliance)
    if mode == "plain":       # the solver as it runs: its own LU, no clocks but the loop's
        _install_start_hook()
    else:
        opts = dict(problem.petsc_options)
        opts.update(pc_type="python", pc_python_type="__main__.TimedLU")
        problem = dataclasses.replace(problem, petsc_options=opts)
        _install_hooks()
    res = fem_ref.solve(problem)
    cpu1, wall1 = time.process_time(), time.perf_counter()
    cpu0, wall0 = _STATE["start"]
    cpu = comm.allreduce(cpu1 - cpu0)
    wall = comm.allreduce(wall1 - wall0, op=MPI.MAX)
    parts = {p: comm.allreduce(_ACC[p]) for p in PARTS}
    parts["rest"] = cpu - sum(v for k, v in parts.items() if k != "rest")
    if comm.rank == 0:
        rec = {"case": case, "root": root, "dofs": int(res.num_dofs), "steps": int(res.steps),
               "iterations": int(np.sum(res.newton_iterations)), "cutbacks": int(res.cutbacks),
               "ranks": comm.size, "cpu": cpu, "wall": wall, "parts": parts,
               "counts": {p: _COUNT[p] for p in PARTS},
               "probe_uy": {n: float(p["uy"][-1]) for n, p in res.probes.items() if not n.startswith("grid:")}}
        with open(out, "w") as fh:
            json.dump(rec, fh)
        shutil.rmtree(out + ".d", ignore_errors=True)


# -- the driver ---------------------------------------------------------------------------------

def _baseline_root(rev):
    return baseline_worktree(rev, "fem_step")


def _launcher():
    """The first MPI launcher that starts one 2-process job for this Python's mpi4py (a venv
    can hold an MPICH mpiexec while Debian's mpi4py is Open MPI)."""
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    probe = "from mpi4py import MPI; c = MPI.COMM_WORLD; c.rank or print(c.size)"
    for cand in (os.path.join(os.path.dirname(sys.executable), "mpiexec"), shutil.which("mpirun"),
                 shutil.which("mpiexec")):
        if cand and os.path.exists(cand):
            out = subprocess.run([cand, "-n", "2", sys.executable, "-c", probe], env=env,
                                 capture_output=True, text=True, timeout=120).stdout.split()
            if out == ["2"]:
                return cand
    raise RuntimeError("no MPI launcher starts a 2-process job for this Python's mpi4py")


LAUNCHER = [None]


def run_case(root, case, ranks, tmp, mode="timed"):
    """case: (scene, overrides); mode "timed" (the split) or "plain" (the loop's total only)."""
    out = os.path.join(tmp, f"{abs(hash(root)) % 10**8}-{time.time_ns()}.json")
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", root, json.dumps(list(case)), out, mode]
    if ranks > 1:
        cmd = [LAUNCHER[0] or _launcher(), "-n", str(ranks)] + cmd
        LAUNCHER[0] = cmd[0]
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if proc.returncode != 0 or not os.path.exists(out):
        raise RuntimeError(f"{case} in {root} failed:\n{proc.stderr[-3000:]}{proc.stdout[-1000:]}")
    with open(out) as fh:
        rec = json.load(fh)
    os.remove(out)
    return rec


def _line(label, r):
    steps, its = r["steps"], max(r["iterations"], 1)
    share = "  ".join(f"{100 * r['parts'][p] / r['cpu']:5.1f}" for p in PARTS)
    return (f"  {label:<14} {r['dofs']:>7} {steps:>5} {its / steps:5.2f} {1e3 * r['cpu'] / steps:9.3f} "
            f"{1e3 * r['wall'] / steps:9.3f} {1e3 * r['cpu'] / its:8.3f}  {share}  "
            f"J {r['counts']['jacobian'] / steps:4.2f} F {r['counts']['factor'] / steps:4.2f}  ranks {r['ranks']}")


def campaign_cases(name, fraction):
    """The FEM runs of a campaign, each cut to `fraction` of its end time:
    [(label, (scene, overrides), full steps, sampled steps)]."""
    sys.path.insert(0, ROOT)
    from compare.campaign_runner import load_campaign
    out = []
    for r in load_campaign(name).runs:
        if r.method != "fem":
            continue
        t, f = r.raw["time"], r.raw["fem"]
        if f.get("fracture", "none") != "none":  # the phase-field solver has no Newmark/SNES step to time here
            continue
        dt = f["dt"] if f.get("scheme", "newmark") == "newmark" else t["end"] / f["steps"]
        full = int(round(t["end"] / dt))
        steps = max(1, int(round(fraction * full)))
        overrides = [f"{k}={v}" for k, v in r.overrides] + [f"time.end={steps * dt!r}"]
        out.append((r.label, (r.scene_name, overrides), full, steps))
    return out


def run_campaign(args, revs, tmp):
    """Estimate of a campaign's FEM stepping time per revision: every FEM run for a fraction
    of its steps, CPU per step times its full number of steps."""
    cases = campaign_cases(args.campaign, args.fraction)
    totals = {label: [0.0, 0.0] for label, _ in revs}
    print(f"campaign {args.campaign}: {len(cases)} FEM runs, each for {args.fraction:.0%} of its steps; "
          f"estimated stepping CPU / wall seconds of the full run")
    for i, (label, case, full, steps) in enumerate(cases):
        order = revs if i % 2 == 0 else revs[::-1]
        line = []
        for rev, root in order:
            r = run_case(root, case, args.ranks, tmp)
            cpu, wall = r["cpu"] / r["steps"] * full, r["wall"] / r["steps"] * full
            totals[rev][0] += cpu
            totals[rev][1] += wall
            line.append(f"{rev}: {cpu:7.1f} / {wall:7.1f} s ({r['iterations'] / r['steps']:.2f} it/step)")
        print(f"  {label:<55} " + "   ".join(line), flush=True)
    for rev, (cpu, wall) in totals.items():
        print(f"  total {rev}: CPU {cpu:.0f} s, wall {wall:.0f} s")
    if len(revs) == 2:
        (a, ta), (b, tb) = list(totals.items())
        print(f"  ratio {b}/{a}: CPU {tb[0] / ta[0]:.2f}x, wall {tb[1] / ta[1]:.2f}x")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--baseline", default=None, help="git revision to compare with (a worktree under /tmp)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--ranks", type=int, default=1)
    ap.add_argument("--json", default=None, help="write every record to this file")
    ap.add_argument("--campaign", default=None, help="estimate the FEM runs of this campaign (e.g. thesis)")
    ap.add_argument("--fraction", type=float, default=0.2, help="share of each campaign run's steps to run")
    ap.add_argument("--worker", nargs=4, metavar=("ROOT", "CASE", "OUT", "MODE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(*args.worker)
        # the python preconditioner's context does not survive PETSc's finalisation at
        # interpreter exit (a segfault after the record is written): leave directly
        from mpi4py import MPI
        sys.stdout.flush()
        MPI.COMM_WORLD.barrier()
        MPI.Finalize()
        os._exit(0)
    import tempfile
    tmp = tempfile.mkdtemp(prefix="fem_step-")
    revs = [("this", ROOT)]
    if args.baseline:
        path, sha = _baseline_root(args.baseline)
        revs.append((f"base {sha[:7]}", path))
    if args.campaign:
        run_campaign(args, revs, tmp)
        shutil.rmtree(tmp, ignore_errors=True)
        return
    print(f"fem_step: {args.ranks} rank(s); per step: iterations, CPU and wall ms, CPU ms per iteration; "
          f"shares of CPU [%]; tangent assemblies (J) and factorisations (F) per step")
    print(f"  {'revision':<14} {'dofs':>7} {'steps':>5} {'it/st':>5} {'cpu ms':>9} {'wall ms':>9} {'ms/it':>8}  "
          + "  ".join(f"{p[:5]:>5}" for p in PARTS))
    records = []
    for case in args.cases:
        print(CASES[case][2])
        runs = {label: [] for label, _ in revs}
        for rep in range(args.repeats):
            order = revs if rep % 2 == 0 else revs[::-1]
            for label, root in order:
                r = run_case(root, CASES[case][:2], args.ranks, tmp)
                r["revision"] = label
                r["plain"] = run_case(root, CASES[case][:2], args.ranks, tmp, "plain")
                runs[label].append(r)
                records.append(r)
                print(_line(label, r), flush=True)
        for label, rs in runs.items():
            # the instrumentation's own cost (clock reads, the Python preconditioner) lands in
            # "rest": the plain run's loop, less the parts as measured, is the rest without it
            plain = statistics.median(r["plain"]["cpu"] / r["plain"]["steps"] for r in rs)
            timed = statistics.median(r["cpu"] / r["steps"] for r in rs)
            parts = statistics.median(sum(v for k, v in r["parts"].items() if k != "rest") / r["steps"] for r in rs)
            print(f"  {label:<14} plain run {1e3 * plain:.3f} CPU ms/step (timed {1e3 * timed:.3f}): rest without "
                  f"the instrumentation {100 * max(plain - parts, 0.0) / plain:.1f} %", flush=True)
        if args.baseline:
            new, base = runs["this"], runs[revs[1][0]]
            cpu = statistics.median(b["cpu"] / b["steps"] / (n["cpu"] / n["steps"]) for n, b in zip(new, base))
            wall = statistics.median(b["wall"] / b["steps"] / (n["wall"] / n["steps"]) for n, b in zip(new, base))
            dev = max(abs(n["probe_uy"][k] - b["probe_uy"][k]) / max(abs(b["probe_uy"][k]), 1e-300)
                      for n, b in zip(new, base) for k in b["probe_uy"])
            print(f"  ratio base/this per step: CPU {cpu:.2f}x, wall {wall:.2f}x "
                  f"(final probe uy, largest relative difference {dev:.1e})", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(records, fh, indent=1)
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()

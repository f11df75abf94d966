"""Campaigns: cache keys, resume after a kill, Dask = process pool, bad campaign files."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from compare.campaign_runner import load_campaign, run_campaign
from compare.rundir import read_run

from conftest import ROOT, femdem

# Small but real: DEM runs of box-12 at two time steps and the analytical cantilever.
SMALL = textwrap.dedent("""
    name = "small"
    description = "test campaign"
    [[study]]
    scene = "box-12"
    methods = ["dem"]
    reference = "none"
    set = { "time.end" = 0.3 }
    [study.sweep]
    "dem.dt" = [5e-4, 2.5e-4, 1.25e-4]
    [[study]]
    scene = "cantilever-gravity-linear"
    methods = ["analytical"]
    reference = "analytical"
    set = { "time.end" = 0.5 }
""")


def _write(tmp_path, text=SMALL, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _norms(out):
    return (Path(out) / "norms.csv").read_text()


def test_cache_and_resume(tmp_path):
    camp = load_campaign(_write(tmp_path))
    assert len(camp.runs) == 4
    assert len({r.key for r in camp.runs}) == 4, "distinct runs have distinct cache keys"
    s1 = run_campaign(camp, tmp_path / "out", progress=lambda *_: None)
    assert s1["ran_now"] == 4
    mtimes = {r.key: (tmp_path / "out" / "runs" / r.key / "meta.json").stat().st_mtime_ns for r in camp.runs}
    s2 = run_campaign(load_campaign(_write(tmp_path)), tmp_path / "out", progress=lambda *_: None)
    assert s2["ran_now"] == 0, "a finished run is never redone"
    assert mtimes == {r.key: (tmp_path / "out" / "runs" / r.key / "meta.json").stat().st_mtime_ns for r in camp.runs}
    for name in ("report.html", "report.md", "summary.json", "norms.csv"):
        assert (tmp_path / "out" / name).is_file()
    html = (tmp_path / "out" / "report.html").read_text()
    assert "data:image/png;base64," in html, "the report is self-contained"


def test_killed_campaign_resumes_without_redoing(tmp_path):
    """Kill `femdem campaign` after its first run is published; the restart runs only the rest."""
    path = _write(tmp_path)
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "compare.cli", "campaign", str(path), "--out", str(out)],
                         cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and len(list((out / "runs").glob("*/meta.json"))) < 1:
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    done = {d.parent.name: d.stat().st_mtime_ns for d in (out / "runs").glob("*/meta.json")}
    assert 1 <= len(done) < 4, done
    summary = run_campaign(load_campaign(path), out, progress=lambda *_: None)
    assert summary["ran_now"] == 4 - len(done)
    for key, mt in done.items():
        assert (out / "runs" / key / "meta.json").stat().st_mtime_ns == mt


@pytest.mark.slow
def test_dask_gives_the_same_norms_as_the_pool(tmp_path):
    distributed = pytest.importorskip("distributed")
    text = SMALL.replace('reference = "none"', 'reference = "none"', 1)
    camp = load_campaign(_write(tmp_path, text))
    run_campaign(camp, tmp_path / "pool", workers=2, progress=lambda *_: None)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        run_campaign(camp, tmp_path / "dask", dask=client, progress=lambda *_: None)
    for r in camp.runs:
        a = read_run(tmp_path / "pool" / "runs" / r.key)
        b = read_run(tmp_path / "dask" / "runs" / r.key)
        for name in a.probes:
            for q, v in a.probes[name].columns.items():
                assert (v == b.probes[name].columns[q]).all() or (v != v).all(), (r.label, name, q)
    assert _norms(tmp_path / "pool") == _norms(tmp_path / "dask")


BAD = [
    ("unknown scene", 'scene = "box-12"', 'scene = "box-13"', "study[0].scene"),
    ("unknown key", 'methods = ["dem"]', 'methods = ["dem"]\ncolour = 1', "study[0].colour"),
    ("empty sweep", '"dem.dt" = [5e-4, 2.5e-4, 1.25e-4]', '"dem.dt" = []', "study[0].sweep.dem.dt"),
    ("reference that does not exist", 'reference = "none"', 'reference = "fem:finest"', "study[0].reference"),
    ("unknown method", 'methods = ["dem"]', 'methods = ["dem", "sph"]', "study[0].methods"),
    ("bad key in a sweep", '"dem.dt" = [5e-4, 2.5e-4, 1.25e-4]', '"dem.radiuss" = [0.1]', "dem.radiuss"),
]


@pytest.mark.parametrize("what,old,new,named", BAD, ids=[b[0] for b in BAD])
def test_bad_campaign_files(tmp_path, what, old, new, named):
    assert old in SMALL
    path = _write(tmp_path, SMALL.replace(old, new, 1))
    r = femdem("campaign", path, "--out", tmp_path / "out")
    assert r.returncode == 2, (what, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and named in lines[0], (what, r.stderr)


def test_zipped_sweep(tmp_path):
    """[study.zip] lists vary together (a radius with the dt it needs); unequal lengths are
    refused naming the table."""
    text = SMALL.split("[[study]]\nscene = \"cantilever")[0] + '[study.zip]\n"dem.dt" = [5e-4, 2.5e-4]\n"time.end" = [0.1, 0.2]\n'
    text = text.replace('[study.sweep]\n"dem.dt" = [5e-4, 2.5e-4, 1.25e-4]\n', "")
    camp = load_campaign(_write(tmp_path, text))
    assert sorted(r.overrides for r in camp.runs) == [(("dem.dt", 2.5e-4), ("time.end", 0.2)),
                                                      (("dem.dt", 5e-4), ("time.end", 0.1))]
    bad = _write(tmp_path, text.replace("[0.1, 0.2]", "[0.1]"), name="bad.toml")
    r = femdem("campaign", bad, "--out", tmp_path / "o")
    assert r.returncode == 2 and "study[0].zip" in r.stderr, r.stderr


PLAIN_NOTCHED_BEAM = ('name = "plain"\ndescription = "x"\n[[study]]\nscene = "notched-beam"\nmethods = ["dem"]\n'
                      'reference = "none"\nprobe = "load"\n')


def test_set_applies_fem_keys_to_fem_runs_only(tmp_path):
    """A study's `set` follows the sweeps' rule: the cracks campaign's fem.* phase-field keys
    reach the FEM run and not the DEM run, whose resolved scene (and so its cache key) is the
    plain scene's, the same as in a study without them."""
    camp = load_campaign("cracks")
    runs = {r.method: r for r in camp.runs}
    assert runs["fem"].raw["fem"]["fracture"] == "phase-field"
    assert runs["fem"].raw["fem"]["phase_field_split"] == "rankine"
    plain = load_campaign(_write(tmp_path, PLAIN_NOTCHED_BEAM))
    dem_plain = [r for r in plain.runs if r.method == "dem"][0]
    assert runs["dem"].raw == dem_plain.raw and runs["dem"].key == dem_plain.key


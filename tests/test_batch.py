"""vbc batch: JOBS files, the local process pool and a real local Ray cluster.

Every output of a batch is compared with the same job run by the single commands (the fitted
model's W at points, the bound and deformed mesh vertices); a rerun must do no work.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import error_line, run_cli

DATA = Path(__file__).resolve().parents[1] / "src" / "vbc" / "data"
G_CAGE, G_MESH = DATA / "2d" / "gingerbread_cage.txt", DATA / "2d" / "gingerbread_mesh.obj"
S_CAGE, S_MESH, S_POSE = DATA / "3d" / "sphere_cage.obj", DATA / "3d" / "sphere_mesh.obj", DATA / "3d" / "sphere_cage_deformed.obj"
TINY = {"steps": 20, "batch": 256}  # tiny fits: the property checked is equality, not quality


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(v) if isinstance(v, str) else repr(v)


def write_jobs(path: Path, jobs: list[dict], defaults: dict | None = None) -> Path:
    lines = []
    if defaults:
        lines += ["[defaults]"] + [f"{k} = {_toml_value(v)}" for k, v in defaults.items()] + [""]
    for j in jobs:
        lines += ["[[job]]"] + [f"{k} = {_toml_value(v)}" for k, v in j.items()] + [""]
    path.write_text("\n".join(lines))
    return path


@pytest.fixture
def assets(tmp_path):
    """A 2D pose of the gingerbread cage (a shear), a self-intersecting cage, and the jobs."""
    d = tmp_path / "assets"
    d.mkdir()
    V = np.loadtxt(G_CAGE)
    c = V.mean(0)
    np.savetxt(d / "ginger_pose.txt", (V - c) @ np.array([[1.1, 0.15], [0.0, 0.95]]) + c)
    (d / "bowtie.txt").write_text("0 0\n1 1\n1 0\n0 1\n")
    jobs = [
        {"name": "ginger", "cage": str(G_CAGE), "mesh": str(G_MESH), "deform": ["ginger_pose.txt"]},
        {"name": "sphere", "cage": str(S_CAGE), "mesh": str(S_MESH), "deform": [str(S_POSE)]},
        {"name": "ginger_wtv", "cage": str(G_CAGE), "energy": "wtv", "seed": 3},
        {"name": "broken", "cage": "bowtie.txt"},
    ]
    return d, jobs


def single_commands(tmp, capsys, cage, mesh, pose, energy="tv", seed=0):
    """The job run by the single commands: vbc fit, vbc bind, vbc deform (model and binding)."""
    tmp.mkdir(parents=True, exist_ok=True)
    model = tmp / "model.vbc"
    mesh_args = ["--mesh", mesh] if mesh else []
    rc, _, err = run_cli(["fit", cage, *mesh_args, "--energy", energy, "--seed", seed, "--steps", TINY["steps"],
                          "--batch", TINY["batch"], "-o", model, "-q"], capsys)
    assert rc == 0, err
    out = {"model": model}
    if mesh:
        rc, _, err = run_cli(["bind", model, mesh, "-o", tmp / "binding.npz", "-q"], capsys)
        assert rc == 0, err
        rc, _, err = run_cli(["deform", model, mesh, pose, "-o", tmp / "deformed.obj", "-q"], capsys)
        assert rc == 0, err
        out.update(binding=tmp / "binding.npz", deformed=tmp / "deformed.obj")
    return out


def assert_same_job(jobdir: Path, ref: dict, pose_stem: str | None):
    """The batch's model gives the single command's W at points; binding and deformed mesh agree."""
    from vbc import load_model
    from vbc.applications.binding import Binding
    from vbc.coordinates import evaluate
    from vbc.geometry.io import read_mesh

    a, b = load_model(jobdir / "model.vbc"), load_model(ref["model"])
    from vbc.geometry.sampling import sample_inside

    X = sample_inside(a.cage, 300, np.random.default_rng(1), unit=False)
    Wa, Wb = evaluate(a, X), evaluate(b, X)
    assert Wa.shape == (300, a.cage.n_vertices)
    np.testing.assert_allclose(Wa, Wb, atol=1e-6)
    np.testing.assert_allclose(Wa @ a.cage.V, X, atol=1e-5 * np.ptp(a.cage.V, axis=0).max())
    if "binding" in ref:
        ba, bb = Binding.load(jobdir / "binding.npz"), Binding.load(ref["binding"])
        np.testing.assert_allclose(ba.X, bb.X)
        np.testing.assert_allclose(ba.W.toarray(), bb.W.toarray(), atol=1e-6)
        da = read_mesh(jobdir / f"deformed_{pose_stem}.obj").V
        db = read_mesh(ref["deformed"]).V
        ext = np.ptp(db, axis=0).max()
        np.testing.assert_allclose(da, db, atol=1e-6 * ext)
        assert np.abs(da - ba.X).max() > 1e-3 * ext  # really deformed


def summary_of(out: Path) -> dict:
    s = json.loads((out / "summary.json").read_text())
    return {r["name"]: r for r in s["jobs"]}


def mtimes(out: Path) -> dict:
    return {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and not p.name.startswith("summary")}


# --------------------------------------------------------------------------- local engine
def test_local_batch_equals_single_commands_and_rerun_does_no_work(assets, tmp_path, capsys):
    d, jobs = assets
    jobs[0].update(finetune=True, finetune_steps=5, figures=["coords"])
    jf = write_jobs(d / "jobs.toml", jobs, defaults=TINY)
    out = tmp_path / "out"
    rc, stdout, err = run_cli(["batch", jf, "-o", out, "--workers", "2"], capsys)
    assert rc == 1, err  # the broken cage fails, the others finish
    assert "Traceback" not in err
    s = summary_of(out)
    assert [s[n]["status"] for n in ("ginger", "sphere", "ginger_wtv", "broken")] == ["done"] * 3 + ["failed"]
    assert "intersects itself" in s["broken"]["error"] and "\n" not in s["broken"]["error"]
    assert s["broken"]["error"].startswith("inputs: cage: ")  # refused as the job starts, before any step
    assert "broken: failed" in err and "ginger: done" in err  # per-job status lines
    assert set(s["ginger"]["outputs"]) == {f"ginger/{f}" for f in (
        "simplices.json", "model.vbc", "finetuned_ginger_pose.vbc", "binding.npz", "deformed_ginger_pose.obj",
        "deformed_ginger_pose_arap.obj", "coords.png")}
    for o in s["ginger"]["outputs"] + s["sphere"]["outputs"]:
        assert (out / o).is_file() and (out / o).stat().st_size > 0
    assert not [p for p in out.rglob(".*") if p.name != ".batch-state.json"]  # no temporary files left
    simp = json.loads((out / "ginger" / "simplices.json").read_text())
    assert simp["used"] == s["ginger"]["results"]["fit"]["simplices"] > 0
    md = (out / "summary.md").read_text()
    assert "| broken | failed |" in md and "intersects itself" in md

    assert_same_job(out / "ginger", single_commands(tmp_path / "g", capsys, G_CAGE, G_MESH, d / "ginger_pose.txt"),
                    "ginger_pose")
    assert_same_job(out / "sphere", single_commands(tmp_path / "s", capsys, S_CAGE, S_MESH, S_POSE),
                    "sphere_cage_deformed")
    assert_same_job(out / "ginger_wtv", single_commands(tmp_path / "w", capsys, G_CAGE, None, None, "wtv", 3),
                    None)
    # the fine-tuned model equals vbc finetune's
    rc, _, err = run_cli(["finetune", tmp_path / "g" / "model.vbc", "--mesh", G_MESH, "--deformed-cage",
                          d / "ginger_pose.txt", "--steps", 5, "-o", tmp_path / "g" / "ft.vbc", "-q"], capsys)
    assert rc == 0, err
    from vbc import load_model
    from vbc.coordinates import evaluate
    from vbc.geometry.io import read_mesh

    X = read_mesh(G_MESH).V[:, :2]
    # the batch worker runs torch on num_cpus = 1 thread, this process on all: float32 sums in
    # another order, which 5 Adam steps carry to ~1e-6 in W (seen 1.5e-6 once), so 1e-5 here
    np.testing.assert_allclose(evaluate(load_model(out / "ginger" / "finetuned_ginger_pose.vbc"), X),
                               evaluate(load_model(tmp_path / "g" / "ft.vbc"), X), atol=1e-5)

    # a rerun does no work: every step skipped, no file rewritten
    before = mtimes(out)
    rc, _, err = run_cli(["batch", jf, "-o", out, "--workers", "1", "--json"], capsys)
    assert rc == 1
    s2 = summary_of(out)
    assert [s2[n]["status"] for n in ("ginger", "sphere", "ginger_wtv")] == ["skipped"] * 3
    assert all(st["status"] == "skipped" for n in ("ginger", "sphere") for st in s2[n]["steps"])
    assert mtimes(out) == before

    # a changed setting reruns the steps that depend on it and nothing else
    jobs[0]["steps"] = 21
    write_jobs(jf, jobs, defaults=TINY)
    rc, _, err = run_cli(["batch", jf, "-o", out, "-q"], capsys)
    st = {x["name"]: x["status"] for x in summary_of(out)["ginger"]["steps"]}
    assert st["simplices"] == "skipped" and st["fit"] == "done" and st["deform:ginger_pose"] == "done"
    assert summary_of(out)["sphere"]["status"] == "skipped"


def test_interrupted_step_resumes(assets, tmp_path, capsys):
    """A step whose state was not recorded (the batch stopped in it) runs again; the others do not."""
    from vbc.batch import load_jobs, run_phase
    from vbc.batch.steps import STATE_FILE

    d, jobs = assets
    jf = write_jobs(d / "jobs.toml", [jobs[0]], defaults=TINY)
    out = tmp_path / "out"
    job = load_jobs(jf)[0].as_dict()  # in-process (the engines are tested above)
    assert run_phase(job, str(out))["status"] == "done"
    state = json.loads((out / "ginger" / STATE_FILE).read_text())
    del state["steps"]["deform:ginger_pose"]  # as if killed while deforming
    (out / "ginger" / "deformed_ginger_pose.obj").unlink()
    (out / "ginger" / STATE_FILE).write_text(json.dumps(state))
    rec = run_phase(job, str(out))
    st = {x["name"]: x["status"] for x in rec["steps"]}
    assert st == {"simplices": "skipped", "fit": "skipped", "bind": "skipped", "deform:ginger_pose": "done"}
    assert (out / "ginger" / "deformed_ginger_pose.obj").is_file()


@pytest.mark.parametrize("body, where", [
    ('[[job]]\nname = "a"\ncage = "{cage}"\nsteps = -3\n', "job 'a' (#1): steps:"),
    ('[[job]]\nname = "a"\ncage = "{cage}"\ncolour = 1\n', "job 'a' (#1): colour: unknown key"),
    ('[[job]]\nname = "a"\ncage = "nope.txt"\n', "job 'a' (#1): cage: nope.txt: no such file"),
    ('[[job]]\nname = "a"\ncage = "{cage}"\n[[job]]\nname = "a"\ncage = "{cage}"\n', "job 'a' (#2): name:"),
    ('[[job]]\nname = "a"\ncage = "{cage}"\nenergy = "l2"\n', "job 'a' (#1): energy:"),
    ('[[job]]\nname = "a"\ncage = "{cage}"\ndeform = ["{cage}"]\n', "job 'a' (#1): deform: needs a mesh"),
    ('[[job]]\nname = "a/b"\ncage = "{cage}"\n', "job 'a/b' (#1): name:"),
    ('[[job]]\ncage = "{cage}"\n', "job #1: name:"),
    ('[[job]]\nname = "a"\ncage = "{cage}"\nsteps = "many"\n', "job 'a' (#1): steps: must be an integer"),
    ('[[job]]\nname = "a"\ncage = "{cage}"\npreset = "huge"\n', "job 'a' (#1): preset:"),
    ('[[job]\nname = "a"\n', "not a valid TOML file"),
    ('title = "x"\n', "unknown top-level key 'title'"),
    ('', "no jobs"),
    ('[[job]]\nname = "' + "n" * 101 + '"\ncage = "{cage}"\n', "is not a folder name: use 1-100"),
    ('[[job]]\nname = "a"\ncage = "{cage}"\nnum_cpus = nan\n', "job 'a' (#1): num_cpus:"),
    ('[[job]]\nname = "a"\ncage = "{cage}"\nsteps = 99999999999999\n', "job 'a' (#1): steps:"),
    ('[job]\nname = "a"\ncage = "{cage}"\n', "[job] is a single table; write each job as [[job]]"),
    ('[[job]]\nname = "../evil"\ncage = "{cage}"\n', "name: '../evil' is not a folder name"),
    ('[[job]]\nname = "a"\ncage = "{cage}"\nmesh = "{mesh}"\nfinetune = true\n',
     "job 'a' (#1): finetune: true fine-tunes for every deform cage, and the job has none"),
    ('[[job]]\nname = "a"\ncage = "{cage}"\nfigures = ["coords"]\nfigure_vertices = [0, 999]\n',
     "job 'a' (#1): figure_vertices: vertex 999 is out of range; the cage has"),
    ('[[job]]\nname = "a"\ncage = "{mesh}"\nfigures = ["coords"]\n', "job 'a' (#1): cage:"),
    ('[defaults]\ncolour = 1\n[[job]]\nname = "a"\ncage = "{cage}"\n', "defaults: colour: unknown key"),
    ('[[job]]\nname = "summary.json"\ncage = "{cage}"\n', "name: 'summary.json' is the batch's own"),
    ('[[job]]\nname = "a"\ncage = "."\n', "job 'a' (#1): cage: .: is a folder"),
    ('[[job]]\nname = "a"\ncage = "{cage}"\nmesh = "{mesh}"\ndeform = ["{pose}", "{pose_arap}"]\n'
     'finetune = ["{pose}"]\n', "steps deform_arap:x and deform:x_arap would both write deformed_x_arap.obj"),
])
def test_bad_jobs_file_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, body, where):
    jf = tmp_path / "jobs.toml"
    for name in ("x", "x_arap"):
        shutil.copy(G_CAGE, tmp_path / f"{name}.txt")
    jf.write_text(body.format(cage=G_CAGE, mesh=G_MESH, pose=tmp_path / "x.txt", pose_arap=tmp_path / "x_arap.txt"))
    out = tmp_path / "out"
    rc, _, err = run_cli(["batch", jf, "-o", out], capsys)
    assert rc == 2
    line = error_line(err)
    assert where in line, line
    assert not out.exists()


@pytest.mark.parametrize("key, value", [("steps", "-3"), ("batch", "0"), ("lr", "-1.0"), ("seed", "-1"),
                                        ("finetune_steps", "0"), ("finetune_batch", "0")])
def test_bad_setting_names_the_jobs_key_not_a_cli_flag(tmp_path, capsys, key, value):
    jf = tmp_path / "jobs.toml"
    jf.write_text(f'[[job]]\nname = "a"\ncage = "{G_CAGE}"\n{key} = {value}\n')
    rc, _, err = run_cli(["batch", jf, "-o", tmp_path / "out"], capsys)
    line = error_line(err)
    assert rc == 2 and f"job 'a' (#1): {key}: must be " in line, line
    assert "--" not in line.split(f"{key}:", 1)[1], line


def test_bad_engine_flags(tmp_path, capsys):
    jf = write_jobs(tmp_path / "jobs.toml", [{"name": "a", "cage": str(G_CAGE)}])
    rc, _, err = run_cli(["batch", jf, "-o", tmp_path / "o", "--workers", "0"], capsys)
    assert rc == 2 and "--workers 0" in error_line(err)
    rc, _, err = run_cli(["batch", jf, "-o", tmp_path / "o", "--workers", str(2**31)], capsys)  # was a traceback
    assert rc == 2 and "--workers 2147483648: must be 1 to 4096" in error_line(err)
    assert not (tmp_path / "o").exists()
    rc, _, err = run_cli(["batch", jf, "-o", tmp_path / "o", "--address", "127.0.0.1:1"], capsys)
    assert rc == 2 and "--engine ray" in error_line(err)


def test_export_step_when_vbc_export_exists(assets, tmp_path, capsys):
    from vbc.batch.jobs import export_available

    if not export_available():
        pytest.skip("this vbc has no 'vbc export' command")
    d, jobs = assets
    jobs[0]["export"] = ["glb"]
    jf = write_jobs(d / "jobs.toml", [jobs[0]], defaults=TINY)
    from vbc.batch import load_jobs, run_phase

    rec = run_phase(load_jobs(jf)[0].as_dict(), str(tmp_path / "out"))
    assert rec["status"] == "done", rec["error"]
    assert "ginger/skinned.glb" in rec["outputs"]
    glb = tmp_path / "out" / "ginger" / "skinned.glb"
    assert glb.read_bytes()[:4] == b"glTF"


# --------------------------------------------------------------------------- Ray
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_address_nothing_listens_at_fails_in_one_line_before_ray_joins(tmp_path, capsys):
    """Not Ray's connection retries: a TCP probe finds the closed port first."""
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'vbc[ray]')")
    from vbc.batch.run import ray_head

    assert ray_head("10.0.0.5:6379") == ("10.0.0.5", 6379)
    assert ray_head("ray://head.example:10001") == ("head.example", 10001)
    assert ray_head("[::1]:6379") == ("::1", 6379)
    assert ray_head("auto") is None and ray_head("local") is None and ray_head("h:99999") is None
    jf = write_jobs(tmp_path / "jobs.toml", [{"name": "a", "cage": str(G_CAGE)}])
    port = _free_port()
    rc, _, err = run_cli(["batch", jf, "-o", tmp_path / "o", "--engine", "ray", "--address",
                          f"127.0.0.1:{port}"], capsys)
    line = error_line(err)
    assert rc == 2 and f"cannot join Ray at 127.0.0.1:{port}: cannot reach 127.0.0.1:{port} (" in line, err
    assert f"ray start --head --port={port}" in line and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o" / "summary.json").exists()


@pytest.fixture
def ray_cluster(monkeypatch):
    """A real local Ray cluster on 127.0.0.1 with 2 CPUs (ray start --head ... ; ray stop)."""
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'vbc[ray]')")
    ray_bin = shutil.which("ray", path=str(Path(sys.executable).parent)) or shutil.which("ray")
    if ray_bin is None:
        pytest.skip("the 'ray' command is not installed")
    port = _free_port()
    tmp = tempfile.mkdtemp(prefix="vbcray", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    # Ray >= 2.61 starts clusters with token authentication: one token for the cluster and this
    # process (older Rays ignore the variable)
    import secrets

    monkeypatch.setenv("RAY_AUTH_TOKEN", secrets.token_hex(16))
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    cmd = [ray_bin, "start", "--head", f"--port={port}", "--node-ip-address=127.0.0.1", "--num-cpus=2",
           "--include-dashboard=false", f"--temp-dir={tmp}", "--disable-usage-stats"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stderr[-2000:]
    try:
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([ray_bin, "stop", "--force"], env=env, capture_output=True, timeout=60)
        shutil.rmtree(tmp, ignore_errors=True)


def _task_workers() -> list[int]:
    """PIDs of Ray worker processes running a batch task (their title is ray::vbc_batch_phase...)."""
    pids = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                cmd = (p / "cmdline").read_bytes()
            except OSError:
                continue
            if cmd.startswith(b"ray::vbc_batch_phase"):
                pids.append(int(p.name))
    return pids


def _batch(jf, out, address, extra=()):
    return [sys.executable, "-m", "vbc", "batch", str(jf), "-o", str(out), "--engine", "ray", "--address",
            address, "-q", *extra]


def test_ray_cluster_batch_equals_single_commands_survives_killed_worker(assets, tmp_path, capsys, ray_cluster):
    d, jobs = assets
    jf = write_jobs(d / "jobs.toml", jobs, defaults=TINY)
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    out1 = tmp_path / "out1"
    r = subprocess.run(_batch(jf, out1, ray_cluster), env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stderr[-3000:]
    s = summary_of(out1)
    assert [s[j["name"]]["status"] for j in jobs] == ["done", "done", "done", "failed"], s
    assert "intersects itself" in s["broken"]["error"]
    assert_same_job(out1 / "ginger", single_commands(tmp_path / "g", capsys, G_CAGE, G_MESH, d / "ginger_pose.txt"),
                    "ginger_pose")
    assert_same_job(out1 / "sphere", single_commands(tmp_path / "s", capsys, S_CAGE, S_MESH, S_POSE),
                    "sphere_cage_deformed")
    assert_same_job(out1 / "ginger_wtv", single_commands(tmp_path / "w", capsys, G_CAGE, None, None, "wtv", 3), None)

    # second batch: kill a worker while it runs a task; Ray retries the task and the batch completes
    out2 = tmp_path / "out2"
    proc = subprocess.Popen(_batch(jf, out2, ray_cluster), env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    killed, t0 = None, time.monotonic()
    while killed is None and proc.poll() is None and time.monotonic() - t0 < 60:
        pids = _task_workers()
        if pids:
            killed = pids[0]
            os.kill(killed, signal.SIGKILL)
        else:
            time.sleep(0.05)
    _, err = proc.communicate(timeout=120)
    assert killed is not None, "no Ray worker was seen running a batch task"
    assert proc.returncode == 1, err[-3000:]
    s2 = summary_of(out2)
    assert [s2[j["name"]]["status"] for j in jobs] == ["done", "done", "done", "failed"], s2
    for name, stem in (("ginger", "ginger_pose"), ("sphere", "sphere_cage_deformed"), ("ginger_wtv", None)):
        ref = {"model": out1 / name / "model.vbc"}
        if stem:
            ref.update(binding=out1 / name / "binding.npz", deformed=out1 / name / f"deformed_{stem}.obj")
        assert_same_job(out2 / name, ref, stem)

    # a rerun does no work
    before = mtimes(out2)
    r = subprocess.run(_batch(jf, out2, ray_cluster), env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stderr[-3000:]
    s3 = summary_of(out2)
    assert [s3[j["name"]]["status"] for j in jobs[:3]] == ["skipped"] * 3
    assert mtimes(out2) == before


def test_an_input_inside_the_outputs_is_refused_before_anything_runs(tmp_path, capsys):
    """A mesh kept at OUTDIR/j/deformed_x.obj was overwritten by job j's own deform step (and the
    next rerun failed on it): refused in one line, nothing written."""
    out = tmp_path / "out"
    (out / "j").mkdir(parents=True)
    shutil.copy(G_MESH, out / "j" / "deformed_x.obj")
    shutil.copy(G_CAGE, tmp_path / "x.txt")
    before = (out / "j" / "deformed_x.obj").read_bytes()
    jf = write_jobs(tmp_path / "jobs.toml", [{"name": "j", "cage": str(G_CAGE), "mesh": str(out / "j" / "deformed_x.obj"),
                                             "deform": [str(tmp_path / "x.txt")], **TINY}])
    rc, _, err = run_cli(["batch", jf, "-o", out, "-q"], capsys)
    assert rc == 2 and "job 'j': mesh:" in error_line(err) and "is written by job 'j''s deform:x step" in err
    assert (out / "j" / "deformed_x.obj").read_bytes() == before and not (out / "summary.json").exists()


def test_a_job_with_a_bad_pose_fails_as_it_starts_and_a_corrupt_output_is_redone(tmp_path, capsys):
    """A pose of another size failed only after the job's fit; now before any step, while the other
    jobs run. A truncated output of a done step (same inputs) was trusted by the rerun; now its
    digest differs and the step runs again."""
    np.savetxt(tmp_path / "short.txt", np.loadtxt(G_CAGE)[:-1])
    jf = write_jobs(tmp_path / "jobs.toml", [{"name": "bad", "cage": str(G_CAGE), "mesh": str(G_MESH),
                                             "deform": [str(tmp_path / "short.txt")]},
                                            {"name": "good", "cage": str(G_CAGE), "simplices": False}],
                    defaults=TINY)
    out = tmp_path / "out"
    rc, _, err = run_cli(["batch", jf, "-o", out, "-q"], capsys)
    s = summary_of(out)
    assert rc == 1 and s["bad"]["error"].startswith("inputs: deform: ") and s["good"]["status"] == "done"
    assert error_line(err).startswith("vbc: error: job 'bad' failed: inputs: deform: ")  # -q still says why
    assert not (out / "bad" / "model.vbc").exists()
    model = out / "good" / "model.vbc"
    data = model.read_bytes()
    model.write_bytes(data[:1000])
    rc, _, err = run_cli(["batch", jf, "-o", out, "-q"], capsys)
    s = summary_of(out)
    assert [x["status"] for x in s["good"]["steps"]] == ["done"] and len(model.read_bytes()) == len(data)
    from vbc import load_model

    assert load_model(model).cage.n_vertices == len(np.loadtxt(G_CAGE))


def test_a_cuda_job_on_a_ray_cluster_without_gpus_is_refused_not_left_waiting(tmp_path, capsys):
    """Its train task asked for a GPU that no node has: Ray waited for one forever."""
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'vbc[ray]')")
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    jf = write_jobs(tmp_path / "jobs.toml", [{"name": "g", "cage": str(G_CAGE), "device": "cuda", **TINY}])
    rc, _, err = run_cli(["batch", jf, "-o", tmp_path / "out", "--engine", "ray", "--workers", "1", "-q"], capsys)
    assert rc == 2 and "job 'g': device: 'cuda', but the Ray cluster has no GPU" in error_line(err)
    assert not (tmp_path / "out").exists()


def test_a_job_folder_that_is_a_file_fails_that_job_in_one_line(tmp_path, capsys):
    """It was "FileExistsError: [Errno 17] ..." (and a traceback where the run marker was cleared)."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "a").write_text("not a folder")
    jf = write_jobs(tmp_path / "jobs.toml", [{"name": "a", "cage": str(G_CAGE), "simplices": False, **TINY}])
    rc, _, err = run_cli(["batch", jf, "-o", out, "-q"], capsys)
    assert rc == 1 and error_line(err) == (f"vbc: error: job 'a' failed: {out / 'a'} exists and is not a folder "
                                           "(the job's outputs go there); move it away")

"""`sfc sweep --case-study 2` on Dask, end to end at a tiny size: real datasets, real trained NN and
CQR models, real closed loops, on a real LocalCluster (scheduler and worker processes); results.csv,
the median / quartile table, the Figure-8 boxplots and the versions; a failed task reported with its
seeds while the sweep goes on; a second invocation redoes only what failed, a third nothing; another
study in the same directory refused. Bad input: one line, exit 2, within seconds. Slow: a worker
killed mid-sweep, and the sweep through the ROS graph (--graph) giving the in-process results."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import ROOT
from support.sweep import SFC, rows_of, stats_of, sweep

VENV_BIN = os.path.join(ROOT, ".venv", "bin")
#: 2 sizes x 2 datasets x NN and CQR, tiny datasets, short training, 3 control steps
TINY = ["--sizes", "200", "400", "--datasets", "2", "--models", "nn", "cqr", "--steps", "3", "--max-epochs", "20"]
N_TASKS = 4 + 8 + 8


def records(out_dir) -> dict:
    """Every finished task's record file -> its mtime (ns)."""
    out = {}
    for sub in ("data", "models", "runs"):
        d = os.path.join(out_dir, sub)
        if os.path.isdir(d):
            for f in os.listdir(d):
                if f.endswith(".record.json"):
                    out[os.path.join(sub, f)] = os.stat(os.path.join(d, f)).st_mtime_ns
    return out


def code_unchanged(start: dict) -> None:
    """The tasks' sources did not change while the test ran (the keys and the manifest hold their
    digests: an edit in the working tree between two invocations makes them other tasks)."""
    from sfc_case_study2.digests import code_digests

    now = code_digests()
    changed = [k for k in ("generate", "train", "run") if now[k] != start[k]]
    if changed:
        pytest.fail(f"the sources of the {', '.join(changed)} tasks were edited while the test ran; run it again")


def one_line_exit_2(proc, *needles):
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)
    return err


def test_tiny_sweep_on_a_local_cluster_reports_failures_and_resumes(tmp_path):
    from sfc_case_study2.digests import code_digests, dataset_seed, model_seed
    from sfc_case_study2.results import COLUMNS

    start = code_digests()
    out = tmp_path / "cs2"
    store = tmp_path / "store"                 # the artifacts apart from the results, as an fsspec URL
    TINY_HERE = [*TINY, "--store", f"file://{store}"]
    # 1. a LocalCluster of 2 workers; one training task fails (fault injection), the sweep goes on
    proc = sweep(out, *TINY_HERE, "--workers", "2", "--inject-failure", "train:nn:400:1", check=1)
    assert "LocalCluster of 2 worker process(es)" in proc.stdout and "dashboard http://" in proc.stdout
    seeds = f"dataset seed {dataset_seed(400, 1)}, model seed {model_seed(400, 1, 'nn')}"
    assert f"task failed: train nn n=400 replica 1 ({seeds})" in proc.stderr, proc.stderr
    assert "injected failure" in proc.stderr
    rows = rows_of(out)
    assert tuple(rows[0].keys()) == COLUMNS
    assert len(rows) == 8
    assert {(int(r["size"]), int(r["replica"]), r["model"]) for r in rows} == {
        (s, d, m) for s in (200, 400) for d in (0, 1) for m in ("nn", "cqr")}
    failed = [r for r in rows if r["status"] != "ok"]
    assert [(r["size"], r["replica"], r["model"]) for r in failed] == [("400", "1", "nn")]
    assert "injected failure" in failed[0]["error"] and failed[0]["violation_share"] == "nan"
    for r in rows:
        size, rep, kind = int(r["size"]), int(r["replica"]), r["model"]
        assert int(r["dataset_seed"]) == dataset_seed(size, rep) and int(r["model_seed"]) == model_seed(size, rep, kind)
        assert int(r["plant_seed"]) == 1 and r["runner"] == "inprocess"
        if r["status"] != "ok":
            continue
        assert int(r["steps"]) == 3 and int(r["warmup_steps"]) == 4 and int(r["fallbacks"]) == 0
        assert 0.0 <= float(r["violation_share"]) <= 1.0 and float(r["avg_relative_violation"]) >= 0
        assert np.isfinite(float(r["avg_stage_cost"])) and float(r["avg_stage_cost"]) < 0
        assert float(r["solve_time_mean_s"]) > 0 and np.isfinite(float(r["test_mse_scaled"]))
        for t in ("generate_wall_s", "train_wall_s", "run_wall_s"):
            assert float(r[t]) > 0, t
        assert r["run_worker"].startswith("tcp://")
        assert os.path.isfile(store / r["dataset"]) and os.path.isfile(store / r["artifact"])
        assert os.path.isfile(store / r["run_artifact"])
    # the dataset was generated with its recorded seed and size, the model trained on that file
    ok = next(r for r in rows if r["status"] == "ok" and r["model"] == "cqr")
    with np.load(store / ok["dataset"]) as z:
        prov = json.loads(str(z["provenance_json"]))
    assert prov["seed"] == int(ok["dataset_seed"]) and prov["n_narx_samples"] >= int(ok["size"])
    with open(store / ok["artifact"]) as fh:
        art = json.load(fh)
    from sfc_case_study2.digests import file_sha256

    assert art["provenance"]["dataset_sha256"] == file_sha256(store / ok["dataset"])
    assert art["training"]["seed"] == int(ok["model_seed"]) and art["kind"] == "cqr"
    # the table (median and quartiles per size and model), the figure, the versions
    table = (out / "table.txt").read_text()
    assert "median [quartiles] over 2 dataset(s)" in table and "7 of 8 runs ok" in table
    assert "steps violating d90 [%]" in table and "closed-loop cost per step" in table
    assert " NN " in table and " CQR " in table and "     200 |" in table and "     400 |" in table
    assert f"FAILED n=400 dataset 1 NN ({seeds}, plant seed 1)" in table
    png = (out / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10000
    versions = (out / "versions.txt").read_text()
    for name in ("python==", "numpy==", "casadi==", "torch==", "dask==2026.11.0", "distributed==2026.11.0",
                 "git_commit "):
        assert name in versions, name
    assert "dask==2026.11.0" in (out / "pip-freeze.txt").read_text()
    st = stats_of(out)
    assert (st["executed_generate"], st["executed_train"], st["executed_run"]) == (4, 7, 7)
    assert st["failed"] == 2 and st["rows_failed"] == 1          # the training and the run after it
    assert st["client_imported_torch"] is False                  # torch only in the workers
    manifest = json.loads((out / "study.json").read_text())
    assert manifest["grid"]["sizes"] == [200, 400] and manifest["grid"]["datasets"] == 2

    assert not os.path.exists(out / "data") and not records(out)
    # 2. the same command: only the failed training and its run are done, nothing else
    before = records(store)
    proc = sweep(out, *TINY_HERE, "--workers", "2")
    code_unchanged(start)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    st = stats_of(out)
    assert (st["submitted"], st["executed_generate"], st["executed_train"], st["executed_run"]) == (2, 0, 1, 1), st
    after = records(store)
    assert {k: after[k] for k in before} == before, "finished tasks were redone"
    assert len(after) == N_TASKS
    rows2 = rows_of(out)
    assert all(r["status"] == "ok" for r in rows2)
    keep = [c for c in COLUMNS if c not in ("status", "error")]
    assert [[r[c] for c in keep] for r in rows2 if r["status"] == "ok" and (r["size"], r["replica"], r["model"])
            != ("400", "1", "nn")] == [[r[c] for c in keep] for r in rows if r["status"] == "ok"]

    # 3. again: nothing at all (no task submitted, no cluster started)
    proc = sweep(out, *TINY_HERE, "--workers", "2")
    code_unchanged(start)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert f"0 dataset(s) generated, 0 model(s) trained, 0 closed loop(s) run, {N_TASKS} cached" in proc.stdout
    st = stats_of(out)
    assert (st["submitted"], st["executed"], st["workers"]) == (0, 0, 0), st
    assert records(store) == after and rows_of(out) == rows2

    # 4. another grid in the same directory: refused; with --force it is this study (all cached)
    small = ["--sizes", "200", "--datasets", "2", "--models", "nn", "--steps", "3", "--max-epochs", "20",
             "--store", f"file://{store}"]
    one_line_exit_2(sweep(out, *small), "holds another study", "sizes", "--force")
    proc = sweep(out, *small, "--force", check=0)
    assert len(rows_of(out)) == 2 and stats_of(out)["submitted"] == 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_bad_input_gives_one_line_and_exit_2_without_working(tmp_path):
    # an unreachable scheduler: the connect timeout (5 s), not a hang (the subprocess' timeout is a
    # budget against a hang, not a speed)
    proc = sweep(tmp_path / "a", "--scheduler", f"tcp://127.0.0.1:{_free_port()}", "--sizes", "300",
                 "--datasets", "1", timeout=300)
    one_line_exit_2(proc, "cannot reach the Dask scheduler at tcp://127.0.0.1:", "within 5 s")
    one_line_exit_2(sweep(tmp_path / "a", "--scheduler", "127.0.0.1:8786"), "expected tcp://HOST:PORT")
    # a grid that cannot fit the disk (estimated before anything runs: nothing generated)
    one_line_exit_2(sweep(tmp_path / "b", "--sizes", str(10**12), "--datasets", "1"), "the grid needs about",
                    "free", "1 datasets of up to 1000000000000 samples")
    assert not os.path.exists(tmp_path / "b" / "data")
    # nonsense
    one_line_exit_2(sweep(tmp_path / "c", "--sizes", "0"), "argument --sizes: '0': must be in 1 ..")
    one_line_exit_2(sweep(tmp_path / "c", "--datasets", "0"), "argument --datasets/--replicas: '0': must be in 1 ..")
    one_line_exit_2(sweep(tmp_path / "c", "--inject-failure", "train:300"), "--inject-failure")
    one_line_exit_2(sweep(tmp_path / "c", "--scenario", "no_such_scenario"), "no_such_scenario")
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "study.json").write_text("{not json")
    one_line_exit_2(sweep(tmp_path / "d", "--sizes", "300"), "unreadable study manifest")


def test_a_worker_without_the_project_is_refused_before_any_task(tmp_path):
    """A scheduler here, a `dask worker` started without the project's environment (no
    scripts/env.sh): the probe names what it cannot import, exit 2, nothing submitted."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=0, dashboard_address=":0", processes=True) as cluster:
        env = {"PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/tmp")}
        worker = subprocess.Popen([os.path.join(VENV_BIN, "dask"), "worker", cluster.scheduler_address,
                                   "--nthreads", "1", "--no-dashboard"], env=env, cwd=str(tmp_path),
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            proc = sweep(tmp_path / "cs2", "--scheduler", cluster.scheduler_address, "--sizes", "300",
                         "--datasets", "1", timeout=120)
            # the probe's refusal, not the worker wait's (test_a_scheduler_without_workers_...)
            one_line_exit_2(proc, "worker tcp://", "cannot import sfc_contract",
                            "the worker's environment lacks the project")
            assert "no Dask worker connected" not in proc.stderr
            assert not os.path.exists(tmp_path / "cs2" / "data")
        finally:
            os.killpg(worker.pid, signal.SIGTERM)
            worker.wait(timeout=30)


@pytest.mark.slow
def test_a_scheduler_without_workers_is_refused_after_the_wait(tmp_path):
    from distributed import LocalCluster
    from sfc_case_study2.cluster import WORKER_WAIT_S

    with LocalCluster(n_workers=0, dashboard_address=":0", processes=True) as cluster:
        t0 = time.monotonic()
        proc = sweep(tmp_path / "cs2", "--scheduler", cluster.scheduler_address, "--sizes", "300",
                     "--datasets", "1", timeout=120)
        one_line_exit_2(proc, "no Dask worker connected to the scheduler within", "dask worker tcp://")
        # refused only once the wait is over (load can only lengthen it: no upper bound)
        assert time.monotonic() - t0 >= WORKER_WAIT_S
        assert f"within {WORKER_WAIT_S:g} s" in proc.stderr, proc.stderr
        assert not os.path.exists(tmp_path / "cs2" / "study.json")


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_loses_no_finished_result(tmp_path):
    """The sweep on this test's LocalCluster (--scheduler); once some tasks are done, a worker that
    is running a task is killed (os._exit in it). Its nanny restarts it, the scheduler reschedules
    the task; every task is executed exactly once, what was finished before the kill is untouched."""
    from distributed import Client, LocalCluster

    out = tmp_path / "cs2"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        cmd = [SFC, "sweep", "--case-study", "2", "--out-dir", str(out), "--no-progress",
               "--scheduler", cluster.scheduler_address, *TINY]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 240
            victim = None
            while victim is None and time.monotonic() < deadline and proc.poll() is None:
                if len(records(out)) >= 4:
                    busy = [w for w, keys in client.processing().items() if keys]
                    if busy:
                        victim = busy[0]
                        break
                time.sleep(0.05)
            assert victim is not None, "no busy worker to kill"
            before = records(out)
            try:
                client.run(os._exit, 1, workers=[victim])
            except Exception:       # the worker dies before it answers
                pass
            stdout, stderr = proc.communicate(timeout=300)
            # the killed worker is gone; its nanny started a new one in its place
            workers = client.scheduler_info()["workers"]
            assert victim not in workers and len(workers) == 2, (victim, list(workers))
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 0, stdout[-3000:] + stderr[-3000:]
    after = records(out)
    assert {k: after[k] for k in before} == before, "a finished task was redone"
    assert len(after) == N_TASKS and len(before) < N_TASKS
    st = stats_of(out)
    assert st["executed"] == N_TASKS and st["failed"] == 0, st
    assert all(r["status"] == "ok" for r in rows_of(out))


@pytest.mark.slow
def test_graph_sweep_gives_the_inprocess_results(tmp_path):
    """--graph runs each closed loop through the real ROS node graph in the worker (its own ROS
    domain); the same store then runs them in-process: same datasets and models (cached), the
    same outlet series bit for bit and the same KPIs."""
    from sfc_bags.reader import open_bag
    from sfc_contract import topics

    out = tmp_path / "cs2"
    grid = ["--sizes", "300", "--datasets", "1", "--models", "nn", "cqr", "--steps", "4", "--max-epochs", "20",
            "--workers", "2"]
    sweep(out, *grid, "--graph", check=0, timeout=600)
    graph = {r["model"]: r for r in rows_of(out)}
    assert {r["runner"] for r in graph.values()} == {"graph"}
    sweep(out, *grid, check=0, timeout=600)
    st = stats_of(out)
    assert (st["executed_generate"], st["executed_train"], st["executed_run"]) == (0, 0, 2)
    inproc = {r["model"]: r for r in rows_of(out)}
    for m in ("nn", "cqr"):
        g, i = graph[m], inproc[m]
        for key in ("steps", "violation_share", "avg_relative_violation", "fallbacks", "dataset_seed", "model_seed",
                    "plant_seed", "artifact"):
            assert g[key] == i[key], (m, key, g[key], i[key])
        assert float(g["avg_stage_cost"]) == pytest.approx(float(i["avg_stage_cost"]), rel=1e-12)
        reader = open_bag(out / g["run_artifact"])
        y = np.array([(o.t_pm_k, o.t_tm_k, o.c_pm_kgkg, o.d10_m, o.d50_m, o.d90_m)
                      for _, o in reader.decoded([topics.OUTLET])])
        with np.load(out / i["run_artifact"]) as z:
            assert y.tobytes() == z["outlet_y"].tobytes(), m


def test_store_on_a_non_local_fsspec_file_system(tmp_path):
    """The Store's remote branch (pipe / put / get through fsspec), on fsspec's in-memory file system."""
    from sfc_case_study2.store import Store

    st = Store("memory://sfc-cs2-test")
    assert not st.local and st.free_bytes() is None
    assert st.read_json("a/b.record.json") is None and not st.exists("a/b.record.json")
    st.write_json("a/b.record.json", {"x": 1})
    assert st.read_json("a/b.record.json") == {"x": 1} and st.exists("a/b.record.json")
    f = tmp_path / "f.bin"
    f.write_bytes(b"\0\1\2")
    st.put(str(f), "data/f.bin")
    d = tmp_path / "bag"
    d.mkdir()
    (d / "metadata.yaml").write_text("x: 1\n")
    st.put(str(d), "runs/k/bag")
    assert st.exists("runs/k/bag/metadata.yaml")
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    assert open(st.local_copy("data/f.bin", str(scratch)), "rb").read() == b"\0\1\2"
    local = Store(f"file://{tmp_path / 'local'}")
    assert local.local and local.free_bytes() > 0
    local.write_json("r.json", {"y": [1, 2]})
    assert json.loads((tmp_path / "local" / "r.json").read_text()) == {"y": [1, 2]}


@pytest.mark.slow
def test_the_tasks_on_an_fsspec_memory_store(tmp_path):
    """generate -> train -> run called as the workers call them, on a non-local store (fsspec memory
    file system, this process): artifacts and records land there, a second call is a cache hit."""
    from sfc_case_study2.digests import code_digests, file_sha256
    from sfc_case_study2.plan import plan, resolve
    from sfc_case_study2.store import Store
    from sfc_case_study2.tasks import TASKS

    from sfc_case_study2 import cli as cs2
    from sfc_experiments.api import scenario_from_args

    url = "memory://sfc-cs2-pipeline"
    args = cs2.build_parser().parse_args(["--sizes", "200", "--datasets", "1", "--models", "nn", "--steps", "3",
                                          "--max-epochs", "10"])
    digests = code_digests()
    p = plan(args, scenario_from_args(args), digests, url)
    g = TASKS["generate"](p["generate"][(200, 0)])
    m = TASKS["train"](p["train"][(200, 0, "nn")], g)
    r = TASKS["run"](p["run"][(200, 0, "nn")], m)
    assert g["executed"] and m["executed"] and r["executed"]
    store = Store(url)
    for rec in (g, m):
        local = store.local_copy(rec["path"], str(tmp_path))
        assert file_sha256(local) == rec["sha256"]
    assert r["kpis"]["steps"] == 3 and store.exists(r["series"])
    assert not TASKS["run"](p["run"][(200, 0, "nn")], m)["executed"]
    done = resolve(store, p)
    assert len(done["generate"]) == len(done["train"]) == len(done["run"]) == 1


def test_seeds_are_distinct_per_size_dataset_and_model():
    from sfc_case_study2.digests import dataset_seed, model_seed
    from sfc_case_study2.plan import PAPER_SIZES

    ds = {dataset_seed(n, r) for n in PAPER_SIZES for r in range(10)}
    assert len(ds) == 240
    ms = {model_seed(n, r, k) for n in PAPER_SIZES for r in range(10) for k in ("nn", "cqr", "bll")}
    assert len(ms) == 720
    assert dataset_seed(1000, 1) == dataset_seed(1000, 1)
    assert len(PAPER_SIZES) == 24 and PAPER_SIZES[0] == 500 and PAPER_SIZES[-1] == 50000
    assert list(PAPER_SIZES) == sorted(set(PAPER_SIZES))


def test_client_side_of_the_sweep_does_not_import_torch():
    code = ("import sys; sys.path[:0] = [%r, %r]; import sfc_case_study2.cli, sfc_case_study2.worker; "
            "print('torch' in sys.modules)" % (os.path.join(ROOT, "sfc_case_study2"),
                                               os.path.join(ROOT, "sfc_experiments")))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "False", out.stdout + out.stderr

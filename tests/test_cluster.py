"""Sweeps kept on disk as members finish, resumed after a kill, and run on a Dask cluster
(a real LocalCluster of 2 worker processes), in the library and the command line.

The library's tests use the tiny synthetic NLP of test_sweep.py (its solve compiles in
seconds); the command line's solve the 4-piece sitting trot.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from jrider.sweep import log_uniform_weights, sweep
from jrider.sweep import store as _store

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from test_sweep import NLP_TINY, TL8, W8  # noqa: E402

distributed = pytest.importorskip("distributed")

W400 = log_uniform_weights(400, low=0.1, high=10.0, seed=3)


def _same(a, b):
    """Two sweeps' results equal member by member, bit for bit."""
    np.testing.assert_array_equal(a.solution.params, b.solution.params)
    np.testing.assert_array_equal(a.objective, b.objective)
    np.testing.assert_array_equal(a.solution.multipliers_ineq, b.solution.multipliers_ineq)
    assert a.status == b.status


@pytest.fixture(scope="module")
def ref8():
    return sweep(NLP_TINY, weights=W8, overrides={"torque_limits": TL8})


@pytest.fixture(scope="module")
def ref400():
    return sweep(NLP_TINY, weights=W400)


# ------------------------------------------------------------------ the store
def test_store_keeps_every_member_and_resume_solves_only_the_missing(tmp_path, ref8):
    path = tmp_path / "st"
    kw = dict(weights=W8, overrides={"torque_limits": TL8}, store=str(path), store_every=3)
    r = sweep(NLP_TINY, **kw)
    _same(r, ref8)
    assert r.resumed == 0
    assert sorted(os.listdir(path)) == ["manifest.json", "shard-000000.npz", "shard-000001.npz",
                                        "shard-000002.npz"]
    # a shard lost (members 3..5): resume solves those three only
    os.remove(path / "shard-000001.npz")
    seen = []
    again = sweep(NLP_TINY, resume=True, progress=lambda d, t, s: seen.append(d), **kw)
    _same(again, ref8)
    assert again.resumed == 5 and seen[-1] == 8 and min(seen) > 5
    # the schedule is the whole batch's: "auto" picks worker processes from 128 members
    from jrider.sweep import PROCESSES_FROM, default_workers
    W = log_uniform_weights(PROCESSES_FROM, seed=5)
    big = sweep(NLP_TINY, weights=W, store=str(tmp_path / "big"), store_every=32)
    assert big.schedule == ("processes" if default_workers() > 1 else "queue")
    np.testing.assert_array_equal(big.solution.params, sweep(NLP_TINY, weights=W, schedule="queue").solution.params)
    # all there: nothing solved, nothing compiled
    full = sweep(NLP_TINY, resume=True, **kw)
    _same(full, ref8)
    assert full.resumed == 8 and full.solve_seconds == 0.0


def test_a_sweep_stopped_part_way_keeps_its_finished_blocks(tmp_path, ref8):
    path = tmp_path / "st"
    kw = dict(weights=W8, overrides={"torque_limits": TL8}, store=str(path), store_every=2)

    def stop(done, total, seconds):
        if done >= 5:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        sweep(NLP_TINY, progress=stop, **kw)
    kept = _store.Store(str(path), "", 8, with_terms=False).load().members
    assert kept.tolist() == [0, 1, 2, 3]          # two whole blocks; the third was cut
    again = sweep(NLP_TINY, resume=True, **kw)
    assert again.resumed == 4
    _same(again, ref8)


def test_a_store_may_hold_the_stores_of_earlier_stages(tmp_path):
    # x0="coarse" keeps the coarse stage's store in store/coarse: the main stage's store
    # opens in that folder, and a stray file beside it is still refused
    path = tmp_path / "st"
    sweep(NLP_TINY, weights=W8, store=str(path / "coarse"), store_every=4)
    res = sweep(NLP_TINY, weights=W8, store=str(path), store_every=4)
    assert os.path.exists(path / _store.MANIFEST) and res.size == 8
    (tmp_path / "other").mkdir()
    sweep(NLP_TINY, weights=W8, store=str(tmp_path / "other" / "coarse"), store_every=4)
    (tmp_path / "other" / "mine.txt").write_text("keep")
    with pytest.raises(_store.StoreError, match="mine.txt"):
        sweep(NLP_TINY, weights=W8, store=str(tmp_path / "other"))


def test_resume_of_another_sweep_is_refused_and_nothing_touched(tmp_path):
    path = tmp_path / "st"
    sweep(NLP_TINY, weights=W8, store=str(path), store_every=4)
    before = {f: (path / f).read_bytes() for f in os.listdir(path)}
    for other in (dict(weights=W8 * 2.0), dict(weights=W8[:7]),
                  dict(weights=W8, overrides={"torque_limits": TL8})):
        with pytest.raises(_store.StoreError, match="another sweep"):
            sweep(NLP_TINY, store=str(path), resume=True, **other)
    with pytest.raises(_store.StoreError, match="resume=True"):
        sweep(NLP_TINY, weights=W8, store=str(path))            # not asked to resume
    assert {f: (path / f).read_bytes() for f in os.listdir(path)} == before
    stray = tmp_path / "notes"
    stray.mkdir()
    (stray / "mine.txt").write_text("keep")
    with pytest.raises(_store.StoreError, match="not empty"):
        sweep(NLP_TINY, weights=W8, store=str(stray))
    assert os.listdir(stray) == ["mine.txt"]
    with pytest.raises(ValueError, match="store=PATH"):
        sweep(NLP_TINY, weights=W8, resume=True)
    with pytest.raises(ValueError, match="store_every"):
        sweep(NLP_TINY, weights=W8, store=str(tmp_path / "z"), store_every=0)


# ------------------------------------------------------------------ a Dask cluster
@pytest.fixture(scope="module")
def client():
    from jrider.sweep import cluster
    c = cluster.local_cluster(2)
    yield c
    cl = c.cluster
    c.close()
    cl.close()


def test_dask_sweep_equals_the_local_sweep(client, ref8, ref400):
    from jrider.sweep import cluster
    assert cluster.worker_threads(client) == 2
    assert cluster.task_size(8, 2) == 1 and cluster.task_size(400, 2) == 12
    assert cluster.task_size(10**5, 2) == cluster.TASK_MEMBERS
    seen = []
    r = sweep(NLP_TINY, weights=W8, overrides={"torque_limits": TL8}, client=client,
              progress=lambda d, t, s: seen.append(d))
    _same(r, ref8)
    assert r.schedule == "dask" and r.chunk == 2 and r.reruns == 0 and seen[-1] == 8
    # the workers keep the program they loaded
    r = sweep(NLP_TINY, weights=W400, client=client)
    _same(r, ref400)
    with pytest.raises(ValueError, match="not schedule 'queue'"):
        sweep(NLP_TINY, weights=W8, client=client, schedule="queue")
    with pytest.raises(ValueError, match="chunk is not an option"):
        sweep(NLP_TINY, weights=W8, client=client, chunk=2)
    with pytest.raises(ValueError, match="needs a dask.distributed Client"):
        sweep(NLP_TINY, weights=W8, schedule="dask")


class _KillOnFirstTask:
    """A worker plugin: its worker kills its own process (as a crash or an out-of-memory
    kill would) as soon as a member task starts executing on it, before the task can
    finish. Installed on one worker only; the restarted worker (a new process) lacks it."""

    def transition(self, key, start, finish, **kwargs):
        if finish == "executing" and str(key).startswith("jrider-sweep-"):
            os.kill(os.getpid(), signal.SIGKILL)


def _install_killer(dask_worker):
    dask_worker.plugins["jrider-test-killer"] = _KillOnFirstTask()
    return True


def test_a_worker_killed_mid_sweep_loses_nothing(client, ref400, tmp_path):
    victim = sorted(client.scheduler_info()["workers"])[0]
    before = client.run(os.getpid)
    assert client.run(_install_killer, workers=[victim]) == {victim: True}
    r = sweep(NLP_TINY, weights=W400, client=client, store=str(tmp_path / "st"))
    assert client.run(os.getpid).get(victim) != before[victim]      # gone, or a new process
    _same(r, ref400)
    assert r.reruns >= 1                     # the killed worker's task, run again elsewhere
    assert r.resumed == 0


# ------------------------------------------------------------------ the command line
CLI = ["--n", "40", "--pieces", "4", "--no-figures", "--store-every", "4"]


def _wait_for_shards(proc, store, n, timeout=600):
    t = time.time()
    while len([f for f in os.listdir(store) if f.endswith(".npz")] if store.exists() else []) < n:
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.time() - t < timeout
        time.sleep(0.02)


def _kept(store) -> int:
    return len(_store.Store(str(store), "", 40, with_terms=True).load().members)


class _InterruptAfter:
    """The command's progress bar, raising KeyboardInterrupt (what Ctrl-C raises) once
    ``n`` members are done."""

    def __init__(self, n):
        self.n = n

    def __call__(self, done, total, seconds):
        if done >= self.n:
            raise KeyboardInterrupt

    def close(self):
        pass


@pytest.mark.usefixtures("persistent_cache_left_as_found")
def test_cli_killed_and_interrupted_then_resumed_equals_an_uninterrupted_run(tmp_path, monkeypatch, capsys):
    import jrider.cli.sweep as cli
    monkeypatch.setenv("JRIDER_CACHE_DIR", str(tmp_path / "xla"))
    out = tmp_path / "run"
    store = out / "members"
    # the uninterrupted run first, in this process: it compiles the program and keeps it
    # in the compilation cache, where the process killed below finds it
    assert cli.main([*CLI, "--out", str(tmp_path / "ref")]) == 0
    assert any((tmp_path / "xla").iterdir()), "the compiled program was not cached"
    capsys.readouterr()
    # a process killed with SIGKILL part-way: its finished shards stay. It runs on one CPU
    # device, as this process's JAX already does, so that it loads the same program
    p = subprocess.Popen([sys.executable, "-m", "jrider", "sweep", *CLI, "--cpu-devices", "1",
                          "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    _wait_for_shards(p, store, 1)
    p.send_signal(signal.SIGKILL)
    p.wait(60)
    kept = _kept(store)
    assert 0 < kept < 40 and not list(store.glob("*.partial"))
    # without --resume the folder is refused, and nothing changes
    assert cli.main([*CLI, "--out", str(out)]) == 2 and "--resume" in capsys.readouterr().err
    assert _kept(store) == kept
    # Ctrl-C part-way through the resumed sweep: a clean stop, exit 130, what is kept said
    monkeypatch.setattr(cli, "_progress_bar", lambda args: _InterruptAfter(kept + 10))
    assert cli.main([*CLI, "--out", str(out), "--resume"]) == cli.INTERRUPTED
    err = capsys.readouterr().err
    kept2 = _kept(store)
    assert kept < kept2 < 40 and f"keeps {kept2} of 40 members" in err and "--resume" in err
    monkeypatch.undo()
    monkeypatch.setenv("JRIDER_CACHE_DIR", str(tmp_path / "xla"))
    # resumed to the end: the results of the uninterrupted run, with fewer solves
    assert cli.main([*CLI, "--out", str(out), "--resume"]) == 0
    assert f"kept {kept2} members" in capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["resumed"] == kept2 and s["solved"] == 40 - kept2 and s["engine"]["kind"] == "local"
    a, b = np.load(out / "sweep.npz"), np.load(tmp_path / "ref" / "sweep.npz")
    for k in ("params", "objective", "status", "terms", "weights", "max_violation"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    # another design into the same folder: refused, nothing overwritten
    before = (out / "sweep.npz").read_bytes()
    assert cli.main([*CLI, "--out", str(out), "--resume", "--seed", "7"]) == 2
    assert "another sweep" in capsys.readouterr().err
    assert (out / "sweep.npz").read_bytes() == before


def test_cli_unreachable_scheduler_is_a_clear_error_within_10_s(tmp_path, capsys):
    from jrider.cli.sweep import main
    t = time.perf_counter()
    out = tmp_path / "o"
    assert main(["--n", "2", "--scheduler", "tcp://127.0.0.1:9", "--no-cache", "--out", str(out)]) == 2
    assert time.perf_counter() - t < 15
    err = capsys.readouterr().err
    assert "no Dask scheduler answered at 'tcp://127.0.0.1:9'" in err
    assert not out.exists()
    assert main(["--n", "2", "--dask-workers", "2", "--chunk", "2", "--out", str(out)]) == 2
    assert "--chunk" in capsys.readouterr().err
    assert main(["--n", "2", "--dask-workers", "0", "--no-cache", "--out", str(out)]) == 2
    assert "needs >= 1 workers, got 0" in capsys.readouterr().err
    assert main(["--n", "2", "--resume", "--force", "--out", str(out)]) == 2
    assert main(["--n", "2", "--store-every", "0", "--out", str(out)]) == 2
    assert not out.exists()


# ------------------------------------------------------------------ designs over riders and saddles
def _table_file(tmp_path, header, rows):
    f = tmp_path / "design.csv"
    f.write_text(",".join(header) + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return str(f)


def test_scaled_model_follows_geometric_similarity():
    import jrider
    from jrider.physics import scaled_model
    m0 = jrider.default_model()
    m = scaled_model(m0, body_mass=1.2, height=1.1)
    np.testing.assert_allclose(m.mass, 1.2 * m0.mass, rtol=1e-15)
    np.testing.assert_allclose(m.inertia, 1.2 * 1.1 ** 2 * m0.inertia, rtol=1e-15)
    for f in ("com", "joint_placement", "load_point"):
        np.testing.assert_allclose(getattr(m, f), 1.1 * getattr(m0, f), rtol=1e-15)
    np.testing.assert_allclose(m.load_magnitude, m0.load_magnitude * np.array([1.2, 1.2, 1.0]), rtol=1e-15)
    np.testing.assert_array_equal(m.saddle_mass, m0.saddle_mass)
    np.testing.assert_array_equal(m.joint_offset, m0.joint_offset)
    with pytest.raises(ValueError, match="height must be a factor > 0"):
        scaled_model(m0, height=0.0)


def test_design_table_of_riders_postures_saddles_and_weights(tmp_path):

    import jrider
    from jrider.physics import data, scaled_model
    from jrider.problem.core import TERM_NAMES
    from jrider.sweep.designs import design_models, design_saddles, load_design_table
    q = list(data.POSTURE_DEG)
    header = ([f"w_{t}" for t in TERM_NAMES] + ["body_mass_factor", "height_factor"]
              + [f"posture_{j}_deg" for j in data.JOINT_NAMES] + ["saddle_amplitude_factor", "saddle_frequency_hz"])
    rows = [[1.0] * 12 + [1.0, 1.0] + q + [1.0, 1 / 1.2], [2.0] * 12 + [1.25, 0.9] + [v + 1 for v in q] + [0.5, 1.0]]
    t = load_design_table(_table_file(tmp_path, header, rows), angle_limits_deg=data.ANGLE_LIMITS_DEG)
    assert t.size == 2 and t.varied == ("weights", "rider", "posture", "saddle")
    np.testing.assert_array_equal(t.weights[1], np.full(12, 2.0))
    np.testing.assert_allclose(t.postures[1], np.deg2rad(np.array(q) + 1))
    models = design_models(t, jrider.default_model())
    np.testing.assert_allclose(models[1].mass, scaled_model(jrider.default_model(), body_mass=1.25).mass)
    saddles = design_saddles(t, jrider.saddle.trot, jrider.saddle.data.TROT)
    np.testing.assert_allclose(float(saddles[1].params["period"]), 1.0)
    ts = np.linspace(0, 1.2, 7)
    y = lambda s: np.asarray(s.state(ts)[0])[..., 1]
    np.testing.assert_allclose(y(saddles[1]) - np.mean(y(saddles[1])),
                               0.5 * (y(jrider.saddle.trot(period=1.0)) - np.mean(y(jrider.saddle.trot(period=1.0)))),
                               atol=1e-12)
    # the sweep's batch of them (a sweep over varied riders and saddles: test_sweep.py)
    from jrider.sweep import prepare_batch
    batch = prepare_batch(NLP_TINY, weights=t.weights, postures=t.postures, models=models, saddles=saddles)
    assert set(batch.varied) == {"weights", "posture", "model", "saddle"} and batch.size == 2
    np.testing.assert_allclose(batch.varied["model"].inertia[1], 1.25 * 0.9 ** 2 * models[0].inertia)
    # only some columns: the rest is the problem's
    t2 = load_design_table(_table_file(tmp_path, ["height_factor"], [[1.0], [1.1], [0.95]]))
    assert t2.size == 3 and t2.varied == ("rider",) and t2.weights is None and t2.postures is None


BAD_TABLES = {
    "unknown column": (["w_T_A", "shoe_size"], [[1, 2]], "unknown column 'shoe_size'"),
    "weights incomplete": (["w_T_A", "height_factor"], [[1, 1]], "needs all 12 columns"),
    "negative factor": (["body_mass_factor"], [[1.0], [-0.5]], "'body_mass_factor', line 3: -0.5 must be > 0"),
    "zero frequency": (["saddle_frequency_hz"], [[0.0]], "'saddle_frequency_hz', line 2: 0.0 must be > 0"),
    "not a number": (["height_factor"], [["tall"]], "'height_factor', line 2: 'tall' is not a number"),
    "NaN": (["height_factor"], [["nan"]], "'height_factor', line 2: 'nan' is not finite"),
    "short row": (["height_factor", "body_mass_factor"], [[1.0]], "line 2 has 1 values for 2 columns"),
    "no members": (["height_factor"], [], "at least one member"),
}


@pytest.mark.parametrize("name", sorted(BAD_TABLES))
def test_bad_design_tables_name_the_column_and_line(name, tmp_path):
    from jrider.sweep.designs import load_design_table
    header, rows, msg = BAD_TABLES[name]
    with pytest.raises(ValueError, match=msg.replace("(", r"\(")):
        load_design_table(_table_file(tmp_path, header, rows))


def test_cli_bad_design_table_and_posture_out_of_range_exit_2_before_solving(tmp_path, capsys):
    from jrider.cli.sweep import main
    from jrider.physics import data
    q = list(data.POSTURE_DEG)
    q[0] = 500.0
    f = _table_file(tmp_path, [f"posture_{j}_deg" for j in data.JOINT_NAMES], [q])
    out = tmp_path / "o"
    assert main([f, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "'posture_A_deg', line 2: 500.0 deg is outside the joint's limits" in err
    f = _table_file(tmp_path, ["w_T_A", "speed"], [[1, 2]])
    assert main([f, "--out", str(out)]) == 2
    assert "unknown column 'speed'" in capsys.readouterr().err
    assert not out.exists()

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


def _kill_if_busy(dask_worker):
    """Run on a worker by client.run: in the middle of a task, the worker kills its own
    process (as a crash or an out-of-memory kill would)."""
    if dask_worker.state.executing:
        os.kill(os.getpid(), signal.SIGKILL)
    return False


def test_a_worker_killed_mid_sweep_loses_nothing(client, ref400, monkeypatch, tmp_path):
    import threading

    from jrider.sweep import cluster
    monkeypatch.setattr(cluster, "task_size", lambda n, threads: 100)   # 4 tasks of ~0.3 s
    pids = set(client.run(os.getpid).values())
    victim = sorted(client.scheduler_info()["workers"])[0]
    killed = []

    def killer():
        t = time.time()
        while not killed and time.time() - t < 120:
            client.run(_kill_if_busy, workers=[victim], on_error="ignore")
            time.sleep(0.02)
            if not pids <= set(client.run(os.getpid, on_error="ignore").values()):
                killed.append(victim)
    th = threading.Thread(target=killer, daemon=True)
    th.start()
    r = sweep(NLP_TINY, weights=W400, client=client, store=str(tmp_path / "st"))
    th.join()
    assert killed, "the worker was never caught in a task"
    _same(r, ref400)
    assert r.reruns >= 1                     # the killed worker's task, started again
    assert r.resumed == 0


# ------------------------------------------------------------------ the command line
def _cli(out, *extra, env):
    return subprocess.Popen([sys.executable, "-m", "jrider", "sweep", "--n", "40", "--pieces", "4",
                             "--no-figures", "--store-every", "4", "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _wait_for_shards(proc, store, n, timeout=600):
    t = time.time()
    while len([f for f in os.listdir(store) if f.endswith(".npz")] if store.exists() else []) < n:
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.time() - t < timeout
        time.sleep(0.02)


def test_cli_killed_and_interrupted_then_resumed_equals_an_uninterrupted_run(tmp_path):
    env = dict(os.environ, JRIDER_CACHE_DIR=str(tmp_path / "xla"))
    ref = _cli(tmp_path / "ref", env=env)                    # compiles; the others load it
    _, err = ref.communicate(timeout=900)
    assert ref.returncode == 0, err[-3000:]
    out = tmp_path / "run"
    store = out / "members"
    # SIGKILL part-way: the finished shards stay
    p = _cli(out, env=env)
    _wait_for_shards(p, store, 1)
    p.send_signal(signal.SIGKILL)
    p.wait(60)
    kept = len(_store.Store(str(store), "", 40, with_terms=True).load().members)
    assert 0 < kept < 40
    # without --resume the folder is refused, and nothing changes
    refused = _cli(out, env=env)
    assert refused.wait(300) == 2 and "--resume" in refused.communicate()[1]
    # Ctrl-C part-way through the resumed run: a clean stop, exit 130, what was kept said
    p = _cli(out, "--resume", env=env)
    _wait_for_shards(p, store, -(-kept // 4) + 1)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 130, err[-3000:]
    assert "interrupted" in err and "--resume" in err
    kept2 = len(_store.Store(str(store), "", 40, with_terms=True).load().members)
    assert kept < kept2 <= 40 and f"keeps {kept2} of 40 members" in err
    # resumed to the end: the results of the uninterrupted run, fewer solves
    p = _cli(out, "--resume", env=env)
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["resumed"] == kept2 and s["solved"] == 40 - kept2 and s["engine"]["kind"] == "local"
    a, b = np.load(out / "sweep.npz"), np.load(tmp_path / "ref" / "sweep.npz")
    for k in ("params", "objective", "status", "terms", "weights"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    # another design into the same folder: refused, nothing overwritten
    before = (out / "sweep.npz").read_bytes()
    p = _cli(out, "--resume", "--seed", "7", env=env)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 2 and "another sweep" in err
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
    assert main(["--n", "2", "--resume", "--force", "--out", str(out)]) == 2
    assert main(["--n", "2", "--store-every", "0", "--out", str(out)]) == 2
    assert not out.exists()

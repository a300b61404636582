"""Tests of jrider.sweep: batched solves equal separate solves, failed members stay
local, sharded == unsharded, chunk padding, multistart, designs, bad input, CLI.

Most tests use a tiny synthetic NLP (4 parameters, ProblemParams leaves) so that the
solver compiles in seconds; the tests on the sitting trot are marked ``slow`` (they compile
the real problem, minutes on 2 cores): run them with ``JRIDER_SLOW=1``.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jrider
from jrider import solver as _solver
from jrider.physics import data
from jrider.problem.core import ProblemParams
from jrider.solver import SolverOptions, Status
from jrider.solver.nlp import NLP
from jrider.sweep import (
    cluster_optima,
    feasible_starts,
    grid_weights,
    interior_centre,
    load_design,
    log_uniform_weights,
    multistart,
    simplex_weights,
    sweep,
)
from jrider.sweep.core import DEFAULT_CHUNK

HERE = os.path.dirname(os.path.abspath(__file__))
slow = pytest.mark.slow

_RNG = np.random.default_rng(42)
_M = _RNG.normal(size=(10, 4)) * 0.3          # theta = posture + M a
_C = _RNG.normal(size=10) * 0.5
_BIAS = _RNG.normal(size=10)


def tiny_params() -> ProblemParams:
    lim = np.deg2rad(np.array(data.ANGLE_LIMITS_DEG))
    return ProblemParams(
        weights=jnp.ones(12), posture=jnp.asarray(np.deg2rad(data.POSTURE_DEG)),
        rate=jnp.asarray(0.5), acceleration=jnp.asarray(0.5), angle_limits=jnp.asarray(lim),
        torque_limits=jnp.full(10, 4.0), model=jrider.default_model(), saddle=jrider.saddle.trot())


def tiny_nlp() -> NLP:
    """4 parameters; a nonconvex least-squares cost weighted by p.weights, one nonlinear
    equality, 'torque' limits |T| <= p.torque_limits, angle limits as affine rows."""

    def theta(a, p):
        return p.posture + _M @ a

    def torque(a, p):
        return 2.0 * (_M @ a) + 0.3 * jnp.sin(3.0 * (_M @ a)) + _BIAS

    def residual(a, p):
        th = theta(a, p)
        rt = jnp.sqrt(p.weights[:10]) * (jnp.sin(th) + _C + 0.5 * (_M @ a) ** 2)
        extra = jnp.sqrt(p.weights[10:]) * jnp.stack([a[0] - 0.3, a[1] * a[2] - 0.1])
        return jnp.concatenate([rt, extra])

    def equality(a, p):
        return jnp.array([a[0] + 0.5 * a[3] ** 2 - 0.2])

    def inequality(a, p):
        T = torque(a, p) / p.torque_limits
        return jnp.concatenate([T - 1.0, -T - 1.0])

    A = np.vstack([_M, -_M])

    def linear_b(p):
        return jnp.concatenate([p.angle_limits[:, 1] - p.posture, p.posture - p.angle_limits[:, 0]])

    return NLP(n_params=4, residual=residual, equality=equality, inequality=inequality,
               linear_A=A, linear_b=linear_b, params=tiny_params())


NLP_TINY = tiny_nlp()
OPTS = SolverOptions()


def _separate(nlp, W, x0=None, warm_start=False, **fields):
    out = []
    for i in range(W.shape[0]):
        p = nlp.params.replace(weights=jnp.asarray(W[i]), **{k: jnp.asarray(v[i]) for k, v in fields.items()})
        out.append(jax.device_get(_solver.solve(nlp, x0=jnp.zeros(4) if x0 is None else x0[i],
                                                params=p, options=OPTS, warm_start=warm_start)))
    return out


# ------------------------------------------------------------------ shared batch
B8 = 8
BAD = 5                                          # member with impossible torque limits
W8 = log_uniform_weights(B8, low=0.1, high=10.0, seed=1)
TL8 = np.full((B8, 10), 4.0)
TL8[BAD] = 1e-3

_SHARDED_SCRIPT = r"""
import json, sys
sys.path.insert(0, {here!r})
import jax, numpy as np
from test_sweep import NLP_TINY, W8, TL8
from jrider.sweep import sweep
assert len(jax.devices()) == 4, jax.devices()
r = sweep(NLP_TINY, weights=W8, overrides={{"torque_limits": TL8}}, chunk=4)   # 1 slot per device: refills
print("JSON" + json.dumps({{"objective": r.objective.tolist(), "params": np.asarray(r.solution.params).tolist(),
                           "status": list(r.status), "n_devices": r.n_devices, "chunk": r.chunk}}))
"""


@pytest.fixture(scope="module")
def sharded_proc():
    """Start the 4-device subprocess early so it compiles while the other tests run."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu")
    proc = subprocess.Popen([sys.executable, "-c", _SHARDED_SCRIPT.format(here=HERE)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    yield proc
    if proc.poll() is None:
        proc.kill()


@pytest.fixture(scope="module")
def sweep8(sharded_proc):
    return sweep(NLP_TINY, weights=W8, overrides={"torque_limits": TL8})


@pytest.fixture(scope="module")
def separate8():
    return _separate(NLP_TINY, W8, torque_limits=TL8)


def test_sweep_of_8_equals_8_separate_solves(sweep8, separate8):
    assert sweep8.size == B8 and sweep8.solution.params.shape == (B8, 4)
    for i, s in enumerate(separate8):
        assert sweep8.status[i] == Status(int(s.status)).name
        np.testing.assert_allclose(sweep8.solution.params[i], s.params, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(sweep8.objective[i], s.objective, rtol=1e-8)
        np.testing.assert_allclose(sweep8.solution.max_violation[i], s.max_violation, rtol=1e-6, atol=1e-9)
    assert sweep8.varied == ("weights", "torque_limits")
    np.testing.assert_array_equal(sweep8.params.weights, W8)


def test_a_warm_sweep_equals_warm_separate_solves(sweep8):
    """Each member warm-started from its neighbour's solution (nearby weights), in one
    sweep and one by one: the same iterates and counts."""
    x0 = np.roll(np.asarray(sweep8.solution.params), 1, axis=0)
    warm = sweep(NLP_TINY, weights=W8, x0=x0, warm_start=True)
    for i, s in enumerate(_separate(NLP_TINY, W8, x0=x0, warm_start=True)):
        assert warm.status[i] == Status(int(s.status)).name == "CONVERGED"
        np.testing.assert_allclose(warm.solution.params[i], s.params, rtol=1e-8, atol=1e-10)
        assert int(warm.solution.inner_iterations[i]) == int(s.inner_iterations)
    with pytest.raises(TypeError, match="warm_start"):
        sweep(NLP_TINY, weights=W8, warm_start="yes")


def test_infeasible_member_is_reported_and_the_rest_solved(sweep8):
    assert sweep8.status[BAD] != "CONVERGED"
    assert sweep8.solution.max_violation[BAD] > 1e-2
    assert not sweep8.feasible()[BAD]
    others = [i for i in range(B8) if i != BAD]
    assert all(sweep8.status[i] == "CONVERGED" for i in others), sweep8.status
    assert np.all(sweep8.solution.max_violation[others] <= 1e-7)
    assert np.all(np.isfinite(sweep8.solution.params))


AL_ONLY = SolverOptions(method="augmented_lagrangian")


@pytest.fixture(scope="module")
def al8():
    """The reference of the other schedules: the AL alone, by the CPU default ("queue":
    one unbatched solve per member)."""
    return sweep(NLP_TINY, weights=W8, overrides={"torque_limits": TL8}, options=AL_ONLY)


def test_refill_with_3_slots_equals_unchunked(al8):
    # (the AL alone: with "auto" the interior point decides every member of this batch,
    # the infeasible one included, and the refill stage has nothing to do)
    seen = []
    r = sweep(NLP_TINY, weights=W8, overrides={"torque_limits": TL8}, chunk=3, options=AL_ONLY,
              progress=lambda done, total, s: seen.append((done, total)))
    # members leave their slots as they finish (not 3 at a time), the next ones come in
    done = [d for d, _ in seen]
    assert r.chunk == 3 and all(t == B8 for _, t in seen) and done[-1] == B8
    assert done == sorted(set(done)) and len(seen) > 3, seen
    # another vmap width rounds differently; the solver's tolerances are 1e-8
    np.testing.assert_allclose(r.solution.params, al8.solution.params, rtol=1e-7, atol=1e-9)
    # (al8's one-member blocks run unbatched, these vmapped over 3: a stopping test met
    # within rounding may come one inner step earlier or later)
    assert np.max(np.abs(r.solution.inner_iterations - al8.solution.inner_iterations)) <= 1
    assert r.status == al8.status and r.status[BAD] == "INFEASIBLE"
    # fewer members than slots at the end: the same compiled code
    r2 = sweep(NLP_TINY, weights=W8[:7], overrides={"torque_limits": TL8[:7]}, chunk=3,
               options=AL_ONLY)
    assert r2.compile_seconds == 0.0 and r2.size == 7


@pytest.mark.slow
def test_static_chunks_with_padding_equal_unchunked(sweep8, al8):
    seen = []
    r = sweep(NLP_TINY, weights=W8, overrides={"torque_limits": TL8}, chunk=3,
              schedule="chunks", progress=lambda done, total, s: seen.append((done, total)))
    # the default method: the interior point's chunks report the members they decided,
    # then the augmented Lagrangian's chunks (of the rest, if any) report theirs
    done = [d for d, _ in seen]
    assert r.chunk == 3 and done == sorted(done) and done[-1] == B8 and len(seen) >= 3, seen
    seen = []
    al = sweep(NLP_TINY, weights=W8, overrides={"torque_limits": TL8}, chunk=3,
               schedule="chunks", options=SolverOptions(method="augmented_lagrangian"),
               progress=lambda done, total, s: seen.append((done, total)))
    assert seen == [(3, 8), (6, 8), (8, 8)]      # 3 + 3 + (2 + 1 pad)
    assert al.status == al8.status and al.status[BAD] == "INFEASIBLE"
    np.testing.assert_allclose(al.solution.params, al8.solution.params, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(r.solution.params, sweep8.solution.params, rtol=1e-7, atol=1e-9)
    assert r.status == sweep8.status
    with pytest.raises(ValueError, match="schedule"):
        sweep(NLP_TINY, weights=W8, schedule="fifo")


def _blas_threads():
    from threadpoolctl import threadpool_info
    return max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")


def test_queue_is_the_cpu_default_and_equals_its_other_widths(sweep8, al8):
    """schedule="auto" on this process's CPUs without a chunk is the work queue of
    single-member solves in host threads; any number of workers gives the same numbers
    (one compiled executable), for both stages, and progress sees each member once."""
    from jrider.sweep import batch_mesh, default_workers, resolve_schedule
    mesh = batch_mesh(jax.devices("cpu")[:1])
    assert resolve_schedule("auto", None, mesh) == "queue"
    assert resolve_schedule("auto", 4, mesh) == "refill"           # a chunk to batch
    assert sweep8.schedule == "queue" and sweep8.n_devices == 1
    assert sweep8.chunk == default_workers() >= 1
    seen, blas = [], []
    blas_before = _blas_threads()
    r = sweep(NLP_TINY, weights=W8, overrides={"torque_limits": TL8}, schedule="queue", chunk=3,
              progress=lambda done, total, s: (seen.append((done, total)), blas.append(_blas_threads())))
    assert r.chunk == 3 and r.compile_seconds == 0.0           # sweep8's executable
    # the workers' LAPACK calls run on one BLAS thread each while they solve, and the
    # process gets its own setting back after
    assert blas == [1] * B8 and _blas_threads() == blas_before
    # the interior point decides every member here (the infeasible one too): one call each
    assert sorted(seen) == [(k, B8) for k in range(1, B8 + 1)], seen
    np.testing.assert_array_equal(r.solution.params, sweep8.solution.params)
    assert r.status == sweep8.status
    al = sweep(NLP_TINY, weights=W8, overrides={"torque_limits": TL8}, schedule="queue", chunk=1,
               options=AL_ONLY)
    np.testing.assert_array_equal(al.solution.params, al8.solution.params)
    assert al.status == al8.status and al.status[BAD] == "INFEASIBLE"
    with pytest.raises(ValueError, match="chunk"):
        sweep(NLP_TINY, weights=W8, schedule="queue", chunk=0)


def test_processes_equal_the_queue_and_keep_their_workers(sweep8):
    """schedule="processes": worker processes pinned to cores, each running the program
    compiled here (the tiny NLP's). The same numbers as the queue's threads (one
    executable), bit for bit; progress sees each member once; the next call reuses the
    workers, and a dead worker is replaced; a worker's failure comes back with its
    traceback; "auto" picks processes from PROCESSES_FROM members. An executable that has
    already run in this process (sweep8's, in threads) was serialised when it was
    compiled, so worker processes load it too."""
    from jrider.sweep import PROCESSES_FROM, batch_mesh, default_workers, processes, resolve_schedule
    if not processes.available():
        pytest.skip("no sched_setaffinity on this platform")
    mesh = batch_mesh(jax.devices("cpu")[:1])
    many = "processes" if default_workers() > 1 else "queue"
    assert resolve_schedule("auto", None, mesh, PROCESSES_FROM) == many
    assert resolve_schedule("auto", None, mesh, PROCESSES_FROM - 1) == "queue"
    assert resolve_schedule("auto", 4, mesh, PROCESSES_FROM) == "refill"
    processes.shutdown()
    trot = NLP_TINY
    W3 = log_uniform_weights(3, low=0.1, high=10.0, seed=0)
    ref = sweep(trot, weights=W3, schedule="queue", chunk=1)
    seen = []
    r = sweep(trot, weights=W3, schedule="processes", chunk=2,
              progress=lambda done, total, s: seen.append((done, total)))
    assert r.schedule == "processes" and r.chunk == 2 and r.n_devices == 1
    assert r.compile_seconds > 0.0                     # the workers started and loaded it
    assert sorted(seen) == [(k, 3) for k in range(1, 4)], seen
    np.testing.assert_array_equal(r.solution.params, ref.solution.params)
    np.testing.assert_array_equal(r.objective, ref.objective)
    np.testing.assert_array_equal(r.terms, ref.terms)
    assert r.status == ref.status
    pids = [w.proc.pid for w in processes._POOL.workers]
    again = sweep(trot, weights=W3[::-1], schedule="processes", chunk=2)
    np.testing.assert_array_equal(again.objective, ref.objective[::-1])
    assert [w.proc.pid for w in processes._POOL.workers] == pids
    assert again.compile_seconds < r.compile_seconds   # nothing to start or load
    processes._POOL.workers[0].proc.kill()
    processes._POOL.workers[0].proc.wait()
    again = sweep(trot, weights=W3, schedule="processes", chunk=2)
    np.testing.assert_array_equal(again.objective, ref.objective)
    assert [w.proc.pid for w in processes._POOL.workers] != pids
    w = processes._POOL.workers[0]
    w.send(("run", "no such program", 0, ()))
    with pytest.raises(processes.WorkerError, match="KeyError"):
        w.receive()
    processes.shutdown()
    assert processes._POOL is None
    with pytest.raises(ValueError, match="chunk"):
        sweep(NLP_TINY, weights=W8, schedule="processes", chunk=0)
    import warnings
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tiny = sweep(NLP_TINY, weights=W8, overrides={"torque_limits": TL8},
                     schedule="processes", chunk=2)
    np.testing.assert_array_equal(tiny.solution.params, sweep8.solution.params)
    assert tiny.schedule == "processes" and not caught, [str(c.message) for c in caught]
    processes.shutdown()


def test_sharded_equals_unsharded(sharded_proc, sweep8):
    out, err = sharded_proc.communicate(timeout=600)
    assert sharded_proc.returncode == 0, err[-3000:]
    line = [ln for ln in out.splitlines() if ln.startswith("JSON")][-1]
    res = json.loads(line[4:])
    assert res["n_devices"] == 4 and res["chunk"] == 4
    assert res["status"] == list(sweep8.status)
    np.testing.assert_allclose(res["params"], sweep8.solution.params, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(res["objective"], sweep8.objective, rtol=1e-8)


def test_multistart_tiny_best_and_optima():
    res = multistart(NLP_TINY, n=8, seed=0, spread=1.0)
    single = _separate(NLP_TINY, np.ones((1, 12)))[0]
    assert res.best_feasible and res.best.objective <= single.objective * (1 + 1e-9)
    assert res.starts.shape == (8, 4) and np.all(res.starts[0] == 0)
    A = NLP_TINY.linear_A
    b = np.asarray(NLP_TINY.linear_b(NLP_TINY.params))
    assert np.all(res.starts @ A.T <= b + 1e-12)                 # starts inside the box
    assert sum(o.count for o in res.optima) <= 8 and res.optima[0].objective == pytest.approx(float(res.best.objective))
    J = [o.objective for o in res.optima]
    assert J == sorted(J)


def test_multistart_takes_its_sweeps_schedule():
    res = multistart(NLP_TINY, n=8, seed=0, spread=1.0)
    chunks = multistart(NLP_TINY, n=8, seed=0, spread=1.0, schedule="chunks")
    np.testing.assert_allclose(np.asarray(chunks.solutions.objective),
                               np.asarray(res.solutions.objective), rtol=1e-9)
    with pytest.raises(ValueError, match="'nope'"):
        multistart(NLP_TINY, n=8, schedule="nope")


# ------------------------------------------------------------------ pure helpers
def test_feasible_starts_respect_limits():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(30, 6))
    b = rng.uniform(0.0, 1.0, size=30)
    b[3] = 0.0
    X = feasible_starts(A, b, 50, seed=1, spread=5.0)
    assert X.shape == (50, 6) and np.all(X[0] == 0)
    assert np.all(X @ A.T <= b + 1e-12)
    with pytest.raises(ValueError, match="outside"):
        feasible_starts(A, -np.ones(30), 4)


def test_feasible_starts_centre_inside_limits_that_exclude_zero():
    # the box 0.3 <= a_i <= 1 (a periodic trot's a = 0 lies outside joint C's limits):
    # the starts are spread about a centre 0.05 inside the box, start 0 is a = 0 itself
    n = 5
    A = np.concatenate([np.eye(n), -np.eye(n)])
    b = np.concatenate([np.ones(n), -0.3 * np.ones(n)])
    c = interior_centre(A, b)
    np.testing.assert_allclose(c, 0.35, atol=1e-8)            # nearest a = 0, 0.05 inside
    X = feasible_starts(A, b, 40, seed=2, spread=1.0)
    assert np.all(X[0] == 0)
    assert np.all(X[1:] @ A.T <= b + 1e-12)
    assert np.all(np.std(X[1:], axis=0) > 0.01)                # spread, not all at the centre
    # a box too thin for the margin gets a smaller one
    b_thin = np.concatenate([0.31 * np.ones(n), -0.3 * np.ones(n)])
    assert np.all(feasible_starts(A, b_thin, 10, seed=2)[1:] @ A.T <= b_thin + 1e-12)


def test_cluster_optima():
    J = np.array([1.0, 1.0 + 1e-9, 2.0, 1.0, 5.0])
    X = np.array([[0.0, 0], [0, 1e-6], [1, 1], [3, 3], [9, 9]])
    opt = cluster_optima(J, X, feasible=[True, True, True, True, False], converged=[1, 0, 1, 1, 1],
                         violation=np.zeros(5))
    assert [o.count for o in opt] == [2, 1, 1]                  # same J, far params: distinct
    assert opt[0].members == (0, 1) and opt[0].n_converged == 1
    assert [o.objective for o in opt] == [1.0, 1.0, 2.0]


def test_designs(tmp_path):
    W = log_uniform_weights(100, low=0.01, high=100, seed=3)
    assert W.shape == (100, 12) and W.min() >= 0.01 and W.max() <= 100
    np.testing.assert_array_equal(W, log_uniform_weights(100, low=0.01, high=100, seed=3))
    S = simplex_weights(50, seed=0)
    assert S.shape == (50, 12) and np.allclose(S.sum(1), 12) and S.min() >= 0
    base = np.arange(1, 13, dtype=float)
    G = grid_weights((0.1, 1, 10), base=base)
    assert G.shape == (27, 12)
    assert np.allclose(G[0], base * 0.1) and np.allclose(G[-1], base * 10)
    assert len({tuple(r) for r in G}) == 27
    assert grid_weights([[1, 2], [3], [4, 5, 6]]).shape == (6, 12)
    with pytest.raises(ValueError):
        grid_weights((1, 2), groups=[(0, 1), (1, 2)])
    np.savetxt(tmp_path / "w.csv", W[:5], delimiter=",", header=",".join(f"w{i}" for i in range(12)))
    np.testing.assert_allclose(load_design(str(tmp_path / "w.csv")), W[:5])
    np.savez(tmp_path / "w.npz", weights=W[:4])
    np.testing.assert_allclose(load_design(str(tmp_path / "w.npz")), W[:4])
    np.savetxt(tmp_path / "bad.csv", W[:3, :5], delimiter=",")
    with pytest.raises(ValueError, match="B x 12"):
        load_design(str(tmp_path / "bad.csv"))


def test_bad_input_names_the_member():
    W = np.ones((4, 12))
    W[2, 7] = -1.0
    with pytest.raises(ValueError, match=r"member 2 .*weight 7 \(T_F\)"):
        sweep(NLP_TINY, weights=W)
    W = np.ones((4, 12))
    W[3, 0] = np.nan
    with pytest.raises(ValueError, match="member 3 has a non-finite"):
        sweep(NLP_TINY, weights=W)
    P = np.tile(np.deg2rad(data.POSTURE_DEG), (5, 1))
    P[1, 6] = np.deg2rad(40.0)                    # elbow hyperextended
    with pytest.raises(ValueError, match=r"member 1, joint E"):
        sweep(NLP_TINY, postures=P)
    with pytest.raises(ValueError, match=r"shape \(B, 12\)"):
        sweep(NLP_TINY, weights=np.ones(12))
    with pytest.raises(ValueError, match="disagree"):
        sweep(NLP_TINY, weights=np.ones((3, 12)), postures=np.tile(np.deg2rad(data.POSTURE_DEG), (4, 1)))
    TL = np.full((3, 10), 4.0)
    TL[1, 2] = 0.0
    with pytest.raises(ValueError, match="member 1: torque limit of joint C"):
        sweep(NLP_TINY, weights=np.ones((3, 12)), overrides={"torque_limits": TL})
    with pytest.raises(ValueError, match="unknown ProblemParams field"):
        sweep(NLP_TINY, overrides={"stiffness": np.ones((3, 2))})
    with pytest.raises(TypeError):
        sweep("trot", weights=np.ones((2, 12)))
    with pytest.raises(ValueError, match="member 1 has a different structure"):
        sweep(NLP_TINY, saddles=[jrider.saddle.trot(), object()])


def test_chunk_is_rounded_to_devices():
    from jrider.sweep.sharding import round_chunk
    assert round_chunk(5, 4) == 8 and round_chunk(8, 4) == 8 and round_chunk(1, 3) == 3
    assert DEFAULT_CHUNK % 8 == 0


def test_module_is_callable():
    import jrider.sweep as js
    import jrider.sweep.designs  # noqa: F401  (the submodule stays reachable as js.designs)
    assert callable(js) and js.designs.N_TERMS == 12


# ------------------------------------------------------------------ the sitting trot (slow)
@slow
def test_multistart_trot_np8():
    problem = jrider.sitting_trot(formulation="thesis", n_pieces=8, limits="grid")
    t = time.perf_counter()
    single = jrider.solve(problem)
    res = multistart(problem, n=16, seed=0, include_coarse=True)
    # start 0 is a = 0, start 1 the coarse start, the rest random
    np.testing.assert_array_equal(res.starts[0], 0.0)
    np.testing.assert_allclose(res.starts[1], jrider.coarse_start(problem).params, rtol=0, atol=1e-14)
    print(f"multistart n=16 on the trot n_p=8: {time.perf_counter() - t:.1f} s; "
          f"single J={float(single.objective):.6g} ({single.status_name}), best J={float(res.best.objective):.6g}, "
          f"optima {[(round(o.objective), o.count) for o in res.optima]}")
    assert res.best_feasible
    assert res.best.objective <= single.objective * (1 + 1e-9)
    assert res.status[1] == "CONVERGED", res.status[1]
    assert res.best.objective <= res.solutions.objective[1] * (1 + 1e-9)
    # the trot has several local optima among these 16 starts: the multistart must
    # report more than one
    assert len(res.optima) >= 2


def test_sweep_over_riders_postures_and_saddles_equals_separate_solves(separate8):
    # (separate8 compiled the single solve of these parameters' structure)
    from jrider.physics import scaled_model
    m0 = NLP_TINY.params.model
    models = [scaled_model(m0, body_mass=1.2, height=0.95), scaled_model(m0, height=1.1)]
    saddles = [jrider.saddle.trot(period=1.0), jrider.saddle.trot(vertical_range=0.05)]
    postures = NLP_TINY.params.posture + np.array([[0.0] * 10, [0.01] * 10])
    r = sweep(NLP_TINY, weights=W8[:2], postures=postures, models=models, saddles=saddles)
    assert set(r.varied) == {"weights", "posture", "model", "saddle"}
    for i in range(2):
        p = NLP_TINY.params.replace(weights=jnp.asarray(W8[i]), posture=jnp.asarray(postures[i]),
                                    model=models[i], saddle=saddles[i])
        one = jax.device_get(_solver.solve(NLP_TINY, x0=jnp.zeros(4), params=p, options=OPTS))
        np.testing.assert_allclose(r.solution.params[i], one.params, rtol=1e-10, atol=1e-12)
        assert r.status[i] == Status(int(one.status)).name


def test_prepare_batch_stacks_models_and_saddles():
    from jrider.sweep import prepare_batch
    models = [jrider.default_model(), jrider.default_model(loads=False), jrider.default_model()]
    saddles = [jrider.saddle.trot(), jrider.saddle.trot(), jrider.saddle.trot()]
    batched, x0, B = prepare_batch(NLP_TINY, models=models, saddles=saddles)
    assert B == 3 and x0.shape == (3, 4) and set(batched) == {"model", "saddle"}
    assert batched["model"].mass.shape == (3, 11)
    np.testing.assert_allclose(batched["model"].load_magnitude[1], 0.0)
    bad = [jrider.default_model(), jrider.default_model()]
    bad[1] = bad[1].with_loads(stirrup=float("nan"))
    with pytest.raises(ValueError, match="models: member 1 has a non-finite"):
        prepare_batch(NLP_TINY, models=bad)


def test_cli_refuses_to_overwrite_and_rejects_bad_designs(tmp_path, capsys):
    from jrider.cli.sweep import main
    out = tmp_path / "run"
    out.mkdir()
    (out / "sweep.npz").write_bytes(b"")
    assert main(["--n", "2", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3\n")
    assert main([str(bad), "--out", str(tmp_path / "r2")]) == 2
    assert "B x 12" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "r3")]) == 2                       # neither file nor --n
    assert not (tmp_path / "r3").exists()
    assert main(["--n", "2", "--pieces", "4", "--start", "coarse", "--out", str(tmp_path / "r4")]) == 2
    assert "--start coarse needs --pieces > 4, got 4" in capsys.readouterr().err
    assert not (tmp_path / "r4").exists()
    # limits held at every instant: refine_sweep keeps no store and runs no exchange
    for extra, named in ((["--exchange"], "--exchange"), (["--resume"], "--resume"),
                         (["--pieces", "6", "--start", "coarse"], "--start coarse")):
        assert main(["--n", "2", "--formulation", "riding", "--limits", "every_instant", *extra,
                     "--out", str(tmp_path / "r5")]) == 2
        err = capsys.readouterr().err
        assert f"--limits every_instant does not take {named}" in err, err
        assert not (tmp_path / "r5").exists()


@slow
def test_cli_sweep_trot(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "jrider", "sweep", "--n", "4", "--pieces", "4",
                        "--out", str(out)], capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "4 members" in r.stderr and "wrote" in r.stderr      # no bar: stderr is a pipe
    for f in ("sweep.npz", "sweep.csv", "summary.json", "pareto.png", "angles.png"):
        assert (out / f).exists(), f
    s = json.loads((out / "summary.json").read_text())
    assert s["members"] == 4 and sum(s["status_counts"].values()) == 4
    assert s["start"] == "zero"                          # --start auto at 4 pieces
    # the default below 128 members: the queue, one worker thread per core on one device
    assert s["schedule"] == "queue" and s["n_devices"] == 1
    assert s["chunk"] == min(4, os.cpu_count())
    z = np.load(out / "sweep.npz")
    assert z["params"].shape == (4, 10) and z["raw_terms"].shape == (4, 12)


_CPU_DEVICES_SCRIPT = """
import jrider, jax, pytest
from jrider.sweep import use_cpu_devices
with pytest.raises(ValueError, match="n = 0"):
    use_cpu_devices(0)
assert use_cpu_devices(3) == 3 and len(jax.devices()) == 3
assert jax.numpy.ones(2).sum() == 2                   # the backend runs now
assert use_cpu_devices(3) == 3                        # the same count: accepted
with pytest.raises(RuntimeError, match="already runs with 3 device"):
    use_cpu_devices(2)
print("ok")
"""


def test_use_cpu_devices_splits_the_host_before_jax_starts_and_checks_after():
    r = subprocess.run([sys.executable, "-c", _CPU_DEVICES_SCRIPT], capture_output=True,
                       text=True, timeout=300, env={k: v for k, v in os.environ.items() if k != "XLA_FLAGS"})
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


def test_cli_rejects_bad_cpu_devices_before_solving(tmp_path, capsys):
    from jrider.cli.sweep import main
    assert main(["--n", "2", "--cpu-devices", "0", "--out", str(tmp_path / "a")]) == 2
    assert "--cpu-devices must be >= 1, got 0" in capsys.readouterr().err
    # this process's JAX already runs with its devices: another count is refused, by name
    n = len(jax.devices("cpu")) + 1
    assert main(["--n", "2", "--cpu-devices", str(n), "--out", str(tmp_path / "b")]) == 2
    assert f"--cpu-devices {n}: " in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_default_chunk_is_one_slot_per_cpu_device():
    from jrider.sweep import batch_mesh, default_chunk
    mesh = batch_mesh(jax.devices("cpu")[:1])
    assert default_chunk(1000, mesh) == 1


@slow
def test_fallback_members_get_their_cost_terms():
    """The thesis default (n_p = 4) is infeasible; capped at 3 Newton iterations the
    interior point gives no verdict on any member, the augmented Lagrangian's refill stage
    decides them, and the cost terms come from that stage's own compiled function (its
    start and terms pieces take arguments of the same shapes: the compile cache is keyed
    by the function as well as the shapes)."""
    problem = jrider.sitting_trot(formulation="thesis", n_pieces=4, limits="grid")
    W = log_uniform_weights(2, low=0.1, high=10.0, seed=0)
    r = sweep(problem, weights=W, chunk=1, options=SolverOptions(interior_max_iter=3))
    assert r.status == ("INFEASIBLE", "INFEASIBLE")
    assert np.all(r.solution.outer_iterations > 1)          # the AL's counts, not the IP's
    assert r.terms.shape == (2, 12) and np.all(np.isfinite(r.terms))
    for i in range(2):
        p = problem.params.replace(weights=jnp.asarray(W[i]))
        np.testing.assert_allclose(r.terms[i], problem.cost_terms(r.solution.params[i], p),
                                   rtol=1e-10)
        np.testing.assert_allclose(np.sum(r.terms[i]), r.solution.objective[i], rtol=1e-8)


@slow
def test_sweep_from_coarse_starts_projects_each_members_coarse_solution():
    # x0="coarse": a sweep of the same members on the 4-piece problem, each member's
    # solution projected with its own boundary values (postures vary here); 4 pieces
    # nest in 8, so each start has that member's coarse angles exactly
    problem = jrider.sitting_trot(formulation="thesis", n_pieces=8, limits="grid")
    postures = np.deg2rad(np.array(data.POSTURE_DEG)) + np.array([[0.0] * 10, [0.02] * 10])
    r = sweep(problem, postures=postures, x0="coarse")
    assert r.coarse is not None and r.coarse.solution.params.shape == (2, 10)
    assert r.coarse.status == ("INFEASIBLE", "INFEASIBLE")       # the thesis' 4 pieces
    assert r.x0.shape == (2, 50) and all(s == "CONVERGED" for s in r.status), r.status
    t = np.linspace(problem.t0, problem.tf, 41)
    coarse = problem.with_pieces(4)
    for i in range(2):
        b = jrider.boundary_values(postures[i], problem.params.rate, problem.params.acceleration)
        np.testing.assert_allclose(problem.spec.evaluate(r.x0[i], b, t),
                                   coarse.spec.evaluate(r.coarse.solution.params[i], b, t),
                                   rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="more than 4 pieces, this one has 4"):
        sweep(jrider.sitting_trot(formulation="thesis", n_pieces=4, limits="grid"), weights=np.ones((2, 12)), x0="coarse")
    with pytest.raises(ValueError, match="x0 must be an array of starts or 'coarse', not 'zero'"):
        sweep(problem, weights=np.ones((2, 12)), x0="zero")
    with pytest.raises(TypeError, match="needs a jrider Problem"):
        sweep(problem.nlp, weights=np.ones((2, 12)), x0="coarse")


@slow
def test_multistart_with_the_coarse_start_is_no_worse_than_it():
    # include_coarse: start 1 is jrider.coarse_start's, so the best member is at most the
    # coarse-start solve's objective (and at most a = 0's, start 0)
    problem = jrider.sitting_trot(formulation="thesis", n_pieces=8, limits="grid")
    res = multistart(problem, n=2, include_coarse=True)      # a = 0 and the coarse start
    start = jrider.coarse_start(problem)
    np.testing.assert_array_equal(res.starts[0], 0.0)
    np.testing.assert_allclose(res.starts[1], start.params, rtol=0, atol=1e-14)
    assert res.status[1] == "CONVERGED", res.status
    assert res.best_feasible
    assert res.best.objective <= min(res.solutions.objective[:2]) * (1 + 1e-12)
    with pytest.raises(ValueError, match="include_coarse with include_zero needs n >= 2, got 1"):
        multistart(problem, n=1, include_coarse=True)
    with pytest.raises(TypeError, match="include_coarse needs a jrider Problem"):
        multistart(problem.nlp, n=2, include_coarse=True)


def test_gradients_of_a_sweep_equal_each_members_own_gradient(sweep8):
    from jrider.sweep import gradients
    g = gradients(NLP_TINY, sweep8)
    assert g.weights.shape == (B8, 12) and g.torque_limits.shape == (B8, 10)
    assert np.all(np.isnan(g.weights[BAD]))                 # INFEASIBLE: no derivative
    # each member's own envelope gradient (equal to grad through the solve: test_implicit)
    for i in (0, 3):
        sol, p = sweep8.member(i)
        own = _solver.objective_gradient(NLP_TINY, sol, params=p)
        np.testing.assert_allclose(g.weights[i], own.weights, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(g.torque_limits[i], own.torque_limits, rtol=1e-10, atol=1e-14)
    assert np.ptp(g.weights[[0, 3]], axis=0).max() > 0          # the members differ

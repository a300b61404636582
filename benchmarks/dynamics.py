"""Inverse-dynamics throughput: jrider vs Pinocchio (C++ RNEA from Python) vs MuJoCo MJX.

    python benchmarks/dynamics.py [--sizes 1000 100000] [--repeats 7] [--no-mjx]

All on the same exported model (jrider.to_urdf / to_mjcf), same random states, float64
(MJX too, since jrider enables x64). Reports evaluations per second (median of repeats,
compile time separately) and ratios to jrider's row-layout core. Derivatives: jrider's
full Jacobian of (torques, horse force, moment) w.r.t. (q, qd, qdd) per state (vmap of
jacfwd) and the reverse-mode gradient of a batch sum, vs Pinocchio's
``computeRNEADerivatives`` loop (which returns the full Jacobians). The results go to
benchmarks/results/dynamics.json (or ``--json PATH``).
"""
from __future__ import annotations

import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

import jrider

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import save_results, timed  # noqa: E402

from jrider.physics.dynamics import rnea, rnea_rows
from jrider.physics.types import BaseState


def states(B, seed=0):
    rng = np.random.default_rng(seed)
    base = BaseState(rng.normal(size=(B, 2)), rng.normal(size=(B, 2)), 5 * rng.normal(size=(B, 2)),
                     0.3 * rng.normal(size=B), rng.normal(size=B), 3 * rng.normal(size=B))
    q, qd, qdd = rng.normal(size=(B, 10)), 2 * rng.normal(size=(B, 10)), 5 * rng.normal(size=(B, 10))
    return base, q, qd, qdd


def bench_jrider(model, B, repeats):
    base, q, qd, qdd = states(B)
    rows = BaseState(*(jnp.asarray(np.moveaxis(f, -1, 0) if i < 3 else f) for i, f in enumerate(base)))
    qT, qdT, qddT = (jnp.asarray(x.T) for x in (q, qd, qdd))
    core = jax.jit(lambda m, b, q, qd, qdd: (lambda o: (o.torques, o.horse_force, o.horse_moment))(
        rnea_rows(m, b, q, qd, qdd)))
    res = {"jrider rows": timed(lambda: core(model, rows, qT, qdT, qddT), repeats)}
    nat = jax.jit(lambda m, b, q, qd, qdd: (lambda o: (o.torques, o.horse_force, o.horse_moment))(
        rnea(m, b, q, qd, qdd)))
    basej = BaseState(*map(jnp.asarray, base))
    qj, qdj, qddj = map(jnp.asarray, (q, qd, qdd))
    res["jrider (B,10) layout"] = timed(lambda: nat(model, basej, qj, qdj, qddj), repeats)

    def total(q, qd, qdd, b):
        # The samples are independent, so the gradient of the batch sum holds every
        # sample's own gradient: one reverse pass over the whole batch.
        o = rnea_rows(model, b, q, qd, qdd)
        return jnp.sum(o.torques ** 2) + jnp.sum(o.horse_force ** 2) + jnp.sum(o.horse_moment ** 2)

    g = jax.jit(jax.grad(total, argnums=(0, 1, 2)))
    res["jrider grad of batch sum (rev)"] = timed(lambda: g(qT, qdT, qddT, rows), repeats)

    def outputs(q, qd, qdd, b):
        o = rnea_rows(model, b, q, qd, qdd)
        return jnp.concatenate([o.torques, o.horse_force, o.horse_moment[None]])

    # Full 13 x 30 Jacobian per state: what Pinocchio's computeRNEADerivatives returns.
    jac = jax.jit(jax.vmap(jax.jacfwd(outputs, argnums=(0, 1, 2)),
                           in_axes=(1, 1, 1, BaseState(1, 1, 1, 0, 0, 0)), out_axes=-1))
    res["jrider full Jacobian (fwd)"] = timed(lambda: jac(qT, qdT, qddT, rows), repeats)
    return res


def bench_pinocchio(model, B, repeats):
    import pinocchio as pin
    pm = pin.buildModelFromXML(jrider.to_urdf(model), pin.JointModelPlanar())
    pm.gravity.linear = np.array([*np.asarray(model.gravity), 0.0])
    pd = pm.createData()
    base, q, qd, qdd = states(B)
    Q = np.zeros((B, pm.nq)); V = np.zeros((B, pm.nv)); A = np.zeros((B, pm.nv))
    Q[:, :2] = base.position; Q[:, 2] = np.cos(base.angle); Q[:, 3] = np.sin(base.angle)
    V[:, :2] = base.velocity; V[:, 2] = base.rate
    A[:, :2] = base.acceleration; A[:, 2] = base.angular_acceleration
    Q[:, 4:], V[:, 3:], A[:, 3:] = q, qd, qdd      # joint order of the URDF tree is irrelevant here

    def loop():
        for i in range(B):
            pin.rnea(pm, pd, Q[i], V[i], A[i])
        return 0

    def loop_d():
        for i in range(B):
            pin.computeRNEADerivatives(pm, pd, Q[i], V[i], A[i])
        return 0

    return {"pinocchio rnea": timed(loop, repeats), "pinocchio rnea derivatives": timed(loop_d, repeats)}


def bench_mjx(model, B, repeats):
    import mujoco
    from mujoco import mjx
    mm = mujoco.MjModel.from_xml_string(jrider.to_mjcf(model))
    mx = mjx.put_model(mm)
    base, q, qd, qdd = states(B)
    qpos = jnp.asarray(np.column_stack([base.position, base.angle, q]))
    qvel = jnp.asarray(np.column_stack([base.velocity, base.rate, qd]))
    qacc = jnp.asarray(np.column_stack([base.acceleration, base.angular_acceleration, qdd]))
    d0 = mjx.make_data(mx)

    @jax.jit
    def inv(qpos, qvel, qacc):
        def one(p, v, a):
            return mjx.inverse(mx, d0.replace(qpos=p, qvel=v, qacc=a)).qfrc_inverse
        return jax.vmap(one)(qpos, qvel, qacc)

    return {"mjx inverse": timed(lambda: inv(qpos, qvel, qacc), repeats)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 100000])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--no-mjx", action="store_true")
    ap.add_argument("--no-pinocchio", action="store_true")
    ap.add_argument("--json", default=None, help="results file (default benchmarks/results/dynamics.json)")
    args = ap.parse_args(argv)
    results = []
    model = jrider.default_model(loads=False)     # peers have no loads: compare like with like
    print(f"device: {jax.devices()[0].device_kind}, x64={jax.config.jax_enable_x64}, "
          f"jax {jax.__version__}")
    for B in args.sizes:
        res = bench_jrider(model, B, args.repeats)
        if not args.no_pinocchio:
            res.update(bench_pinocchio(model, B, max(1, args.repeats // 3)))
        if not args.no_mjx:
            res.update(bench_mjx(model, B, args.repeats))
        ref = B / res["jrider rows"][1]
        print(f"\nbatch {B}")
        print(f"{'method':30s} {'evals/s':>12s} {'jrider/this':>12s} {'first call s':>13s}")
        for name, (first, med) in res.items():
            rate = B / med
            print(f"{name:30s} {rate:12.4g} {ref / rate:12.2f} {first:13.3f}")
            results.append(dict(batch=B, method=name, evaluations_per_second=rate,
                                jrider_rows_ratio=ref / rate, first_call_seconds=first,
                                warm_median_seconds=med))
    save_results(results, args.json)


if __name__ == "__main__":
    main()

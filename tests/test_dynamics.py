"""Inverse dynamics: against Pinocchio, balance laws, finite differences, closed forms."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import jrider
from jrider.physics import model as M
from jrider.physics.dynamics import inverse_dynamics, rnea, rnea_rows, rnea_rows_compact
from jrider.physics.kinematics import forward_kinematics, rider_com_offset, to_rows
from jrider.physics.model import default_model
from jrider.physics.types import BaseState

pin = pytest.importorskip("pinocchio")


def random_state(rng, batch=()):
    b = BaseState(
        position=rng.normal(size=batch + (2,)), velocity=rng.normal(size=batch + (2,)),
        acceleration=5 * rng.normal(size=batch + (2,)), angle=0.3 * rng.normal(size=batch),
        rate=rng.normal(size=batch), angular_acceleration=3 * rng.normal(size=batch))
    q = rng.normal(size=batch + (10,))
    qd = 2 * rng.normal(size=batch + (10,))
    qdd = 5 * rng.normal(size=batch + (10,))
    return b, q, qd, qdd


def test_float64_everywhere():
    out = inverse_dynamics(default_model(), *random_state(np.random.default_rng(0)))
    for leaf in jax.tree_util.tree_leaves(out):
        assert leaf.dtype == jnp.float64


# ---------------------------------------------------------------- Pinocchio reference
def _pin_model(model):
    pm = pin.buildModelFromXML(jrider.to_urdf(model), pin.JointModelPlanar())
    pm.gravity.linear = np.array([*np.asarray(model.gravity), 0.0])
    return pm


def _pin_rnea(model, pm, base, q, qd, qdd):
    """Pinocchio RNEA on the exported URDF; external loads built from Pinocchio's own frames."""
    pd = pm.createData()
    th = float(base.angle)
    c, s = np.cos(th), np.sin(th)
    R = np.array([[c, -s], [s, c]])
    w = float(base.rate)
    vb = R.T @ np.asarray(base.velocity)                    # body-frame velocity of M4
    ab = R.T @ np.asarray(base.acceleration) - w * np.array([-vb[1], vb[0]])
    qq, vv, aa = np.zeros(pm.nq), np.zeros(pm.nv), np.zeros(pm.nv)
    qq[:4] = [*np.asarray(base.position), c, s]
    vv[:3] = [*vb, w]
    aa[:3] = [*ab, float(base.angular_acceleration)]
    jid = {n: pm.getJointId(n) for n in M.JOINT_NAMES}
    for j, n in enumerate(M.JOINT_NAMES):
        qq[pm.joints[jid[n]].idx_q] = q[j]
        vv[pm.joints[jid[n]].idx_v] = qd[j]
        aa[pm.joints[jid[n]].idx_v] = qdd[j]
    pin.forwardKinematics(pm, pd, qq)
    link_joint = [pm.getJointId("root_joint")] + [jid[n] for n in M.JOINT_NAMES]
    fext = [pin.Force.Zero() for _ in range(pm.njoints)]
    for i in range(len(M.LOAD_NAMES)):
        lj = link_joint[M.LOAD_LINK[i]]
        d = np.array([*np.asarray(model.load_direction[i]), 0.0])
        if M.LOAD_FRAME[i] >= 0:
            d = pd.oMi[link_joint[M.LOAD_FRAME[i]]].rotation @ d
        f_world = float(model.load_magnitude[M.LOAD_KIND[i]]) * d
        f_local = pd.oMi[lj].rotation.T @ f_world
        p_local = np.array([*np.asarray(model.load_point[i]), 0.0])
        fext[lj] += pin.Force(f_local, np.cross(p_local, f_local))
    tau = pin.rnea(pm, pd, qq, vv, aa, fext)
    T = np.array([tau[pm.joints[jid[n]].idx_v] for n in M.JOINT_NAMES])
    return T, R @ tau[:2], tau[2], pd


@pytest.mark.parametrize("loads", [False, True])
def test_matches_pinocchio_rnea(loads):
    model = default_model(loads=loads)
    pm = _pin_model(model)
    rng = np.random.default_rng(1 + loads)
    for _ in range(5):
        base, q, qd, qdd = random_state(rng)
        out = inverse_dynamics(model, base, q, qd, qdd)
        T, F, Mz, pd = _pin_rnea(model, pm, base, q, qd, qdd)
        np.testing.assert_allclose(out.torques, T, rtol=0, atol=1e-8)
        np.testing.assert_allclose(out.horse_force, F, rtol=0, atol=1e-8)
        np.testing.assert_allclose(out.horse_moment, Mz, rtol=0, atol=1e-8)
        # The URDF's joint frames sit where jrider's kinematics puts the joints.
        kin = forward_kinematics(model, BaseState(*map(jnp.asarray, base)), q, qd, qdd)
        for j, n in enumerate(M.JOINT_NAMES):
            np.testing.assert_allclose(pd.oMi[pm.getJointId(n)].translation[:2],
                                       kin.joint_position[j], atol=1e-12)


def test_compact_form_matches_pinocchio_and_the_walk():
    """rnea_rows_compact (whole link arrays, incidence matrices) against Pinocchio and the
    link-by-link walk rnea_rows: values in both layouts (one sample, a time batch),
    first and second derivatives, and vmap over riders. The compact form runs under jit
    (the form the problem's programs use; op by op it is several times slower), the walk
    op by op (its programs compile slowly)."""
    model = default_model(loads=True)
    pm = _pin_model(model)
    rng = np.random.default_rng(11)
    compact = jax.jit(rnea_rows_compact)
    for _ in range(3):
        base, q, qd, qdd = random_state(rng)
        out = compact(model, *to_rows(BaseState(*map(jnp.asarray, base)), q, qd, qdd))
        T, F, Mz, _ = _pin_rnea(model, pm, base, q, qd, qdd)
        np.testing.assert_allclose(out.torques, T, rtol=0, atol=1e-8)
        np.testing.assert_allclose(out.horse_force, F, rtol=0, atol=1e-8)
        np.testing.assert_allclose(out.horse_moment, Mz, rtol=0, atol=1e-8)
    base, q, qd, qdd = random_state(rng, batch=(7,))
    rows = to_rows(BaseState(*map(jnp.asarray, base)), q, qd, qdd)
    for a, b in zip(compact(model, *rows), rnea_rows(model, *rows)):
        assert a.shape == b.shape and a.dtype == jnp.float64
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-11)

    def flat(fn, mdl):
        return lambda qq: jnp.concatenate([jnp.ravel(x) for x in fn(mdl, rows[0], qq, *rows[2:])])
    q_rows = rows[1]
    for order in (jax.jacfwd, lambda f: jax.jacfwd(jax.jacrev(lambda x: jnp.sum(f(x) ** 2)))):
        np.testing.assert_allclose(jax.jit(order(flat(rnea_rows_compact, model)))(q_rows),
                                   order(flat(rnea_rows, model))(q_rows), rtol=1e-11, atol=1e-8)
    models = jax.vmap(lambda s: model.replace(mass=model.mass * s))(jnp.linspace(0.8, 1.2, 3))
    batched = jax.jit(jax.vmap(rnea_rows_compact, in_axes=(0, None, None, None, None)))(models, *rows)
    for i in range(3):
        ref = rnea_rows(jax.tree.map(lambda x: x[i], models), *rows)
        np.testing.assert_allclose(batched.torques[i], ref.torques, rtol=1e-13, atol=1e-11)



def test_compact_form_depends_on_the_rates_only_through_squared_link_rates():
    """rnea_rows_compact(..., omega_sq=u): given the angles, the inverse dynamics depends
    on the rates only through the squared absolute link rates u = (w_base + ANCESTRY
    qd)^2, and is affine in u (what the problem's structured Hessian relies on)."""
    from jrider.physics.model import ANCESTRY
    model = default_model(loads=True)
    rng = np.random.default_rng(12)
    base, q, qd, qdd = random_state(rng, batch=(5,))
    b, q, qd, qdd = to_rows(BaseState(*map(jnp.asarray, base)), q, qd, qdd)
    omega = b.rate[None] + jnp.asarray(ANCESTRY) @ qd                  # (11, 5)
    compact = jax.jit(rnea_rows_compact)
    ref = compact(model, b, q, qd, qdd)
    out = compact(model, b, q, jnp.zeros_like(qd), qdd, omega_sq=omega ** 2)
    for x, y in zip(out, ref):
        np.testing.assert_allclose(x, y, rtol=1e-13, atol=1e-11)
    flat = lambda u: jnp.concatenate([jnp.ravel(x) for x in rnea_rows_compact(
        model, b, q, jnp.asarray(rng.normal(size=qd.shape)), qdd, omega_sq=u)])
    u0 = omega ** 2
    second = jax.jit(jax.jacfwd(jax.jacfwd(flat)))(u0)
    assert float(jnp.max(jnp.abs(second))) == 0.0                      # affine in u
    du = jnp.asarray(rng.normal(size=u0.shape))
    flat_jit = jax.jit(flat)
    np.testing.assert_allclose(flat_jit(u0 + du) - flat_jit(u0), jax.jvp(flat_jit, (u0,), (du,))[1],
                               rtol=1e-9, atol=1e-9)

def test_urdf_names_and_angles():
    model = default_model()
    pm = _pin_model(model)
    names = [pm.names[i] for i in range(1, pm.njoints)]
    assert names[0] == "root_joint" and set(names[1:]) == set(M.JOINT_NAMES)
    assert set(model.link_names) <= {f.name for f in pm.frames}


def test_mjcf_loads_in_mujoco():
    mujoco = pytest.importorskip("mujoco")
    model = default_model(loads=False)
    mm = mujoco.MjModel.from_xml_string(jrider.to_mjcf(model))
    assert mm.nq == 13 and mm.nbody == 12
    np.testing.assert_allclose(mm.body_mass[1:].sum(), float(model.rider_mass + model.saddle_mass))
    # MuJoCo's inverse dynamics on the same state equals jrider's (no loads).
    rng = np.random.default_rng(5)
    base, q, qd, qdd = random_state(rng)
    base = base._replace(rate=np.float64(0.0), velocity=np.zeros(2))   # slide/hinge base: world-frame rates
    md = mujoco.MjData(mm)
    md.qpos[:] = [*base.position, base.angle, *q]
    md.qvel[:] = [*base.velocity, base.rate, *qd]
    md.qacc[:] = [*base.acceleration, base.angular_acceleration, *qdd]
    mujoco.mj_inverse(mm, md)
    out = inverse_dynamics(model, base, q, qd, qdd)
    np.testing.assert_allclose(md.qfrc_inverse[3:], out.torques, atol=1e-8)
    np.testing.assert_allclose(md.qfrc_inverse[:2], out.horse_force, atol=1e-8)


# ---------------------------------------------------------------- balance laws
def test_whole_body_balance():
    """F_horse + sum m g + sum F_ext = sum m a_C, and the moment balance about M4."""
    model = default_model(loads=True)
    rng = np.random.default_rng(2)
    base, q, qd, qdd = random_state(rng)
    out = inverse_dynamics(model, base, q, qd, qdd)
    kin = forward_kinematics(model, BaseState(*map(jnp.asarray, base)), q, qd, qdd)
    m = np.asarray(model.mass)
    g = np.asarray(model.gravity)
    aC = np.asarray(kin.com_acceleration)
    rC = np.asarray(kin.com_position) - base.position
    # saddle kinematics, from link 1
    th, w, al = base.angle, base.rate, base.angular_acceleration
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    es = R @ np.asarray(model.saddle_com)
    perp = lambda v: np.array([-v[..., 1], v[..., 0]]).T
    a_s = base.acceleration + al * perp(es) - w ** 2 * es
    ms, Is = float(model.saddle_mass), float(model.saddle_inertia)
    # external loads, recomputed here from the model's definition
    F_ext, M_ext = np.zeros(2), 0.0
    ang = np.asarray(kin.link_angle)
    joint_pos = np.asarray(kin.joint_position) - base.position
    origins = np.vstack([np.zeros(2), joint_pos])
    rot = lambda a: np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    for i in range(4):
        link, frame = M.LOAD_LINK[i], M.LOAD_FRAME[i]
        d = np.asarray(model.load_direction[i])
        if frame >= 0:
            d = rot(ang[frame]) @ d
        f = float(model.load_magnitude[M.LOAD_KIND[i]]) * d
        r = origins[link] + rot(ang[link]) @ np.asarray(model.load_point[i])
        F_ext += f
        M_ext += r[0] * f[1] - r[1] * f[0]
    lhs = np.asarray(out.horse_force) + (m.sum() + ms) * g + F_ext
    rhs = (m[:, None] * aC).sum(0) + ms * a_s
    np.testing.assert_allclose(lhs, rhs, atol=1e-9)
    cross = lambda a, b: a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    I = np.asarray(model.inertia)
    lhs_m = float(out.horse_moment) + np.sum(cross(rC, m[:, None] * g)) + cross(es, ms * g) + M_ext
    rhs_m = (np.sum(I * np.asarray(kin.link_angular_acceleration)) + np.sum(cross(rC, m[:, None] * aC))
             + Is * al + cross(es, ms * a_s))
    np.testing.assert_allclose(lhs_m, rhs_m, atol=1e-9)


# ---------------------------------------------------------------- kinematics vs FD
def test_velocities_and_accelerations_match_finite_differences():
    model = default_model()
    rng = np.random.default_rng(3)
    A, W, P = rng.normal(size=10), 1 + rng.random(10) * 3, rng.random(10) * 6

    def traj(t):
        q = A * jnp.sin(W * t + P)
        qd = A * W * jnp.cos(W * t + P)
        qdd = -A * W ** 2 * jnp.sin(W * t + P)
        base = BaseState(jnp.stack([3 * t, 0.03 * jnp.sin(10 * t)]),
                         jnp.stack([3.0 + 0 * t, 0.3 * jnp.cos(10 * t)]),
                         jnp.stack([0 * t, -3 * jnp.sin(10 * t)]),
                         0.05 * jnp.sin(5 * t), 0.25 * jnp.cos(5 * t), -1.25 * jnp.sin(5 * t))
        return forward_kinematics(model, base, q, qd, qdd)

    t, h = 0.37, 1e-5
    k0, kp, km = traj(t), traj(t + h), traj(t - h)
    fd = lambda f: (getattr(kp, f) - getattr(km, f)) / (2 * h)
    for pos, vel, acc in [("joint_position", "joint_velocity", "joint_acceleration"),
                          ("com_position", "com_velocity", "com_acceleration"),
                          ("link_angle", "link_rate", "link_angular_acceleration")]:
        np.testing.assert_allclose(fd(pos), getattr(k0, vel), rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(fd(vel), getattr(k0, acc), rtol=1e-6, atol=1e-6)


# ---------------------------------------------------------------- closed form
def test_one_link_pendulum_closed_form():
    """Only the thigh has mass; base at rest: T_A = (I + m l^2) a - m g l cos(phi)."""
    base_model = default_model(loads=False, saddle=False)
    mass = np.zeros(11); mass[1] = 7.0
    inertia = np.zeros(11); inertia[1] = 0.12
    model = base_model.replace(mass=jnp.asarray(mass), inertia=jnp.asarray(inertia))
    l = float(model.com[1, 0])
    rng = np.random.default_rng(4)
    for _ in range(5):
        q, qd, qdd = rng.normal(size=(3, 10))
        base = BaseState(np.zeros(2), np.zeros(2), np.zeros(2), 0.0, 0.0, 0.0)
        out = inverse_dynamics(model, base, q, qd, qdd)
        phi = q[0]
        expected = (0.12 + 7.0 * l ** 2) * qdd[0] - 7.0 * 9.81 * l * np.cos(phi)
        np.testing.assert_allclose(out.torques[0], expected, rtol=1e-12)
        np.testing.assert_allclose(out.torques[1:], 0.0, atol=1e-12)


# ---------------------------------------------------------------- gradients and vmap
def test_check_grads_dynamics():
    model = default_model()
    base, q, qd, qdd = random_state(np.random.default_rng(6))
    base = BaseState(*map(jnp.asarray, base))

    def f(q, qd, qdd, mass):
        out = rnea(model.replace(mass=mass), base, q, qd, qdd)
        return jnp.concatenate([out.torques, out.horse_force, out.horse_moment[None]])

    check_grads(f, (jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd), model.mass),
                order=2, modes=("fwd", "rev"), atol=1e-5, rtol=1e-5)


def test_vmap_equals_loop_and_leading_axes():
    model = default_model()
    base, q, qd, qdd = random_state(np.random.default_rng(7), batch=(6,))
    base = BaseState(*map(jnp.asarray, base))
    batched = jax.vmap(rnea, in_axes=(None, 0, 0, 0, 0))(model, base, q, qd, qdd)
    leading = inverse_dynamics(model, base, q, qd, qdd)
    for i in range(6):
        bi = jax.tree_util.tree_map(lambda x: x[i], base)
        single = inverse_dynamics(model, bi, q[i], qd[i], qdd[i])
        for a, b, c in zip(batched, leading, single):
            np.testing.assert_allclose(a[i], c, rtol=1e-13, atol=1e-11)
            np.testing.assert_allclose(b[i], c, rtol=1e-13, atol=1e-11)


def test_vmap_over_anthropometry_needs_no_recompile():
    model = default_model()
    base, q, qd, qdd = random_state(np.random.default_rng(8))
    base = BaseState(*map(jnp.asarray, base))
    scale = jnp.linspace(0.8, 1.2, 5)
    models = jax.vmap(lambda s: model.replace(mass=model.mass * s))(scale)
    f = jax.jit(jax.vmap(rnea, in_axes=(0, None, None, None, None)))
    out1 = f(models, base, q, qd, qdd)
    out2 = f(jax.vmap(lambda s: model.replace(mass=model.mass * s))(scale * 1.1), base, q, qd, qdd)
    assert f._cache_size() == 1
    assert not np.allclose(out1.torques, out2.torques)
    # torques are affine in mass only through gravity+inertia: compare with a loop
    for i, s in enumerate(np.asarray(scale)):
        ref = rnea(model.replace(mass=model.mass * s), base, q, qd, qdd)
        np.testing.assert_allclose(out1.torques[i], ref.torques, rtol=1e-12, atol=1e-10)


def test_loads_switch():
    base, q, qd, qdd = random_state(np.random.default_rng(9))
    on = inverse_dynamics(default_model(loads=True), base, q, qd, qdd)
    off = inverse_dynamics(default_model(loads=False), base, q, qd, qdd)
    # knee friction and stirrup change the leg torques; the head's does not change
    assert abs(float(on.torques[0] - off.torques[0])) > 1.0
    np.testing.assert_allclose(on.torques[9], off.torques[9], atol=1e-12)


def test_default_model_numbers():
    model = default_model()
    np.testing.assert_allclose(float(model.rider_mass), 81.4, rtol=1e-12)
    np.testing.assert_allclose(float(model.joint_placement[1, 0]), 0.436, rtol=1e-12)  # thigh
    one_side = default_model(bilateral=False)
    np.testing.assert_allclose(float(one_side.rider_mass), 81.4 - 18.5, rtol=1e-12)
    assert model.link_names[3] == "foot" and model.joint_names[3] == "L5"


def test_default_posture_is_the_riding_posture():
    """Table A.21: ear-shoulder-hip-heel close to one vertical line; trunk upright."""
    model = default_model()
    q = np.deg2rad(np.array(jrider.physics.data.POSTURE_DEG))
    base = BaseState(np.zeros(2), np.zeros(2), np.zeros(2), 0.0, 0.0, 0.0)
    kin = forward_kinematics(model, base, q, np.zeros(10), np.zeros(10))
    jp = np.asarray(kin.joint_position)
    hip, knee, ankle, shoulder, head_joint = jp[0], jp[1], jp[2], jp[5], jp[9]
    assert knee[0] > hip[0] + 0.2 and knee[1] > hip[1]           # knee forward and below
    assert abs(ankle[0] - hip[0]) < 0.10                         # heel under the hip
    assert abs(shoulder[0] - hip[0]) < 1e-12 and shoulder[1] < hip[1]   # upright trunk
    assert abs(head_joint[0] - hip[0]) < 1e-12
    # foot points forward, slightly down, toe higher than heel is not required; elbow ahead
    assert jp[6][0] > shoulder[0] and jp[6][1] > shoulder[1]
    com = rider_com_offset(model, 0.0, q)
    assert -0.05 < float(com[0]) < 0.15 and float(com[1]) < 0                 # above the seat


# ---------------------------------------------------------------- bad input
def test_bad_input_errors():
    model = default_model()
    base, q, qd, qdd = random_state(np.random.default_rng(10))
    with pytest.raises(ValueError, match="trailing dimension 10"):
        inverse_dynamics(model, base, q[:9], qd, qdd)
    bad = q.copy(); bad[4] = np.nan
    with pytest.raises(ValueError, match="non-finite.*T12"):
        inverse_dynamics(model, base, bad, qd, qdd)
    with pytest.raises(ValueError, match="BaseState.position"):
        inverse_dynamics(model, base._replace(position=np.zeros(3)), q, qd, qdd)
    with pytest.raises(ValueError, match="BaseState.rate"):
        inverse_dynamics(model, base._replace(rate=np.inf), q, qd, qdd)
    mass = np.asarray(model.mass).copy(); mass[2] = -1.0
    fields = {f: getattr(model, f) for f in model.__dataclass_fields__}
    fields["mass"] = mass
    with pytest.raises(ValueError, match="mass must be >= 0: shank"):
        M.make_model(**fields)
    with pytest.raises(KeyError, match="unknown joint name 'knee'"):
        M.joint_index("knee")
    with pytest.raises(TypeError):
        inverse_dynamics("not a model", base, q, qd, qdd)

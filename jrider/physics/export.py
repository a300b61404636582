"""Export the rider to URDF and MJCF, so other tools can load, view and check the same body.

Both exports have the base link = link 1 with its frame at M4, revolute joints about z,
joint angle == jrider's theta (the constant offsets sit in the joint origins), and link and
joint names == ``model.link_names`` / ``model.joint_names``. The saddle is merged into
link 1's inertia. External loads are not part of either format: apply them yourself
(``model.load_point`` etc.). Out-of-plane inertias are set equal to the planar one, which
keeps the tensor physical and does not affect planar motion.
"""
from __future__ import annotations

import numpy as np

from jrider.physics import model as _m
from jrider.physics.model import RiderModel


def _link_inertials(model: RiderModel):
    """Per-link (mass, com (2,), planar inertia) with the saddle merged into link 1."""
    mass = np.asarray(model.mass, dtype=float)
    com = np.asarray(model.com, dtype=float)
    inertia = np.asarray(model.inertia, dtype=float)
    if mass.ndim != 1:
        raise ValueError("export needs an unbatched RiderModel")
    ms = float(model.saddle_mass)
    out = [(float(mass[i]), com[i].copy(), float(inertia[i])) for i in range(_m.N_LINKS)]
    if ms > 0:
        m0, c0, i0 = out[0]
        cs = np.asarray(model.saddle_com, dtype=float)
        mt = m0 + ms
        ct = (m0 * c0 + ms * cs) / mt
        it = i0 + m0 * np.sum((c0 - ct) ** 2) + float(model.saddle_inertia) + ms * np.sum((cs - ct) ** 2)
        out[0] = (mt, ct, it)
    return out


def to_urdf(model: RiderModel, *, name: str = "jrider_rider") -> str:
    """URDF text of the rider (see module docstring). Gravity is not part of URDF: the
    world frame is jrider's (y down), so set the simulator's gravity to ``model.gravity``."""
    inert = _link_inertials(model)
    place = np.asarray(model.joint_placement, dtype=float)
    offset = np.asarray(model.joint_offset, dtype=float)
    lines = ['<?xml version="1.0"?>', f'<robot name="{name}">']
    for i, lname in enumerate(_m.LINK_NAMES):
        m, c, iz = inert[i]
        lines += [
            f'  <link name="{lname}">',
            '    <inertial>',
            f'      <origin xyz="{c[0]:.17g} {c[1]:.17g} 0" rpy="0 0 0"/>',
            f'      <mass value="{m:.17g}"/>',
            f'      <inertia ixx="{iz:.17g}" ixy="0" ixz="0" iyy="{iz:.17g}" iyz="0" izz="{iz:.17g}"/>',
            '    </inertial>',
            '  </link>',
        ]
    for j, jname in enumerate(_m.JOINT_NAMES):
        parent = _m.LINK_NAMES[_m.JOINT_PARENT[j]]
        child = _m.LINK_NAMES[j + 1]
        lines += [
            f'  <joint name="{jname}" type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="{child}"/>',
            f'    <origin xyz="{place[j, 0]:.17g} {place[j, 1]:.17g} 0" rpy="0 0 {offset[j]:.17g}"/>',
            '    <axis xyz="0 0 1"/>',
            '    <limit lower="-6.3" upper="6.3" effort="1000" velocity="100"/>',
            '  </joint>',
        ]
    lines.append('</robot>')
    return "\n".join(lines) + "\n"


def to_mjcf(model: RiderModel, *, name: str = "jrider_rider", floating_base: bool = True) -> str:
    """MJCF text of the rider. With ``floating_base`` the base carries slide joints
    ``base_x``, ``base_y`` and a hinge ``base_angle`` (world x, y, z): qpos = (x_M4, y_M4,
    angle, theta_1..theta_10). Gravity is ``model.gravity`` (y down)."""
    inert = _link_inertials(model)
    place = np.asarray(model.joint_placement, dtype=float)
    offset = np.asarray(model.joint_offset, dtype=float)
    g = np.asarray(model.gravity, dtype=float)
    children = {i: [] for i in range(_m.N_LINKS)}
    for j in range(_m.N_JOINTS):
        children[int(_m.JOINT_PARENT[j])].append(j)

    def body(i, indent, joint_xml, pos, yaw):
        m, c, iz = inert[i]
        pad = "  " * indent
        q = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        out = [f'{pad}<body name="{_m.LINK_NAMES[i]}" pos="{pos[0]:.17g} {pos[1]:.17g} 0" '
               f'quat="{q[0]:.17g} 0 0 {q[3]:.17g}">']
        out += [pad + "  " + x for x in joint_xml]
        out.append(f'{pad}  <inertial pos="{c[0]:.17g} {c[1]:.17g} 0" mass="{m:.17g}" '
                   f'diaginertia="{iz:.17g} {iz:.17g} {iz:.17g}"/>')
        for j in children[i]:
            out += body(j + 1, indent + 1,
                        [f'<joint name="{_m.JOINT_NAMES[j]}" type="hinge" axis="0 0 1" damping="0" limited="false"/>'],
                        place[j], offset[j])
        out.append(f"{pad}</body>")
        return out

    base_joints = []
    if floating_base:
        base_joints = [
            '<joint name="base_x" type="slide" axis="1 0 0" limited="false"/>',
            '<joint name="base_y" type="slide" axis="0 1 0" limited="false"/>',
            '<joint name="base_angle" type="hinge" axis="0 0 1" limited="false"/>',
        ]
    lines = [f'<mujoco model="{name}">',
             f'  <option gravity="{g[0]:.17g} {g[1]:.17g} 0" integrator="Euler"/>',
             '  <compiler angle="radian" autolimits="true"/>',
             '  <worldbody>']
    lines += body(0, 2, base_joints, (0.0, 0.0), 0.0)
    lines += ['  </worldbody>', '</mujoco>']
    return "\n".join(lines) + "\n"

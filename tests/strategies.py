"""Hypothesis strategies: random serial arms written as URDF text (loaded through the same
``load_arm`` path as real files)."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

AXES = ["1 0 0", "0 1 0", "0 0 1", "0 -1 0", "0.6 0.8 0", "0 0.6 0.8"]


@st.composite
def serial_arm_urdf(draw: st.DrawFn, min_joints: int = 1, max_joints: int = 7) -> str:
    """A fixed-base serial arm of revolute joints with random axes, link lengths, masses and
    box inertias (Ixx = m (b² + c²)/12 ...: positive definite, triangle inequality holds)."""
    n = draw(st.integers(min_joints, max_joints))
    parts = ['<?xml version="1.0"?>', '<robot name="random_arm">', '  <link name="link0"/>']
    offset = 0.1  # the first joint sits 0.1 m above the base; each next one at the link's tip
    for i in range(1, n + 1):
        length = draw(st.floats(0.05, 0.4))
        mass = draw(st.floats(0.1, 2.0))
        width = draw(st.floats(0.02, 0.08))
        axis = draw(st.sampled_from(AXES))
        ixx = iyy = mass * (width**2 + length**2) / 12
        izz = mass * (2 * width**2) / 12
        parts += [
            f'  <joint name="j{i}" type="revolute">',
            f'    <parent link="link{i - 1}"/>',
            f'    <child link="link{i}"/>',
            f'    <origin xyz="0 0 {offset:.6g}" rpy="0 0 0"/>',
            f'    <axis xyz="{axis}"/>',
            '    <limit lower="-3.0" upper="3.0" effort="100" velocity="10"/>',
            "  </joint>",
            f'  <link name="link{i}">',
            "    <inertial>",
            f'      <origin xyz="0 0 {length / 2:.6g}" rpy="0 0 0"/>',
            f'      <mass value="{mass:.6g}"/>',
            f'      <inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" '
            f'izz="{izz:.6g}"/>',
            "    </inertial>",
            "  </link>",
        ]
        offset = length
    parts.append("</robot>")
    return "\n".join(parts)


def random_q(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-2.5, 2.5, size=n)

"""Generate ``robots/a2085.urdf`` (the ball on the flange) and ``robots/a2085_gripper.urdf`` (the
parallel gripper) from the kit's element chain (:mod:`robots.a2085`).

The URDF is the one description of the arm: Pinocchio loads it (model + coal collision model) and
MuJoCo loads the same file (:mod:`robots.mujoco_model` adds actuators, sensors and gearbox
parameters on top). Run ``python -m robots.a2085_urdf`` after changing :mod:`robots.a2085`; a test
checks that the committed files are current.

Frames follow HEBI's conventions exactly: each actuator's input frame has z along its output axis,
the output frame is the input frame translated by the module height along z and rotated by the
joint angle about z, so joint zeros and directions mean the same as on the real arm. Every
actuator's mass sits on its input (housing) side, as in libhebi.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from robots import a2085
from robots.a2085 import ACTUATORS, HEAVY_BRACKET, LIGHT_BRACKET, LINK_EXTENSION, LINK_MASS, LINK_TUBE_RADIUS

Vec = Sequence[float]


def _num(x: float) -> str:
    """Shortest text that reads back as exactly the same float."""
    return repr(float(x))


def _fmt(v: Vec) -> str:
    return " ".join(_num(x) for x in v)


def _inertial(mass: float, com: Vec, inertia: Vec) -> str:
    ixx, iyy, izz, ixy, ixz, iyz = inertia
    return (
        f'    <inertial><origin xyz="{_fmt(com)}" rpy="0 0 0"/><mass value="{_num(mass)}"/>'
        f'<inertia ixx="{_num(ixx)}" iyy="{_num(iyy)}" izz="{_num(izz)}" '
        f'ixy="{_num(ixy)}" ixz="{_num(ixz)}" iyz="{_num(iyz)}"/></inertial>\n'
    )


def _box(center: Vec, half: Vec) -> str:
    size = [2 * h for h in half]
    return (
        f'    <collision><origin xyz="{_fmt(center)}" rpy="0 0 0"/>'
        f'<geometry><box size="{_fmt(size)}"/></geometry></collision>\n'
    )


def _tube(extension: float) -> str:
    # A cylinder along the link's x axis, 20 mm above the output face (the link's tube axis).
    return (
        f'    <collision><origin xyz="{_fmt((extension / 2, 0, 0.02))}" rpy="0 {_num(math.pi / 2)} 0"/>'
        f'<geometry><cylinder radius="{_num(LINK_TUBE_RADIUS)}" length="{_num(extension)}"/></geometry>'
        "</collision>\n"
    )


def _sphere(center: Vec, radius: float) -> str:
    return (
        f'    <collision><origin xyz="{_fmt(center)}" rpy="0 0 0"/>'
        f'<geometry><sphere radius="{_num(radius)}"/></geometry></collision>\n'
    )


def _link(name: str, body: str = "") -> str:
    return f'  <link name="{name}">\n{body}  </link>\n'


def _fixed(name: str, parent: str, child: str, xyz: Vec, rpy: Vec = (0, 0, 0)) -> str:
    return (
        f'  <joint name="{name}" type="fixed"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/></joint>\n'
    )


def _revolute(index: int, parent: str, child: str) -> str:
    spec = ACTUATORS[index]
    limits = a2085.joint_limits()
    return (
        f'  <joint name="{a2085.JOINT_NAMES[index]}" type="revolute"><parent link="{parent}"/>'
        f'<child link="{child}"/><origin xyz="0 0 {_num(spec.output_z)}" rpy="0 0 0"/><axis xyz="0 0 1"/>'
        f'<limit lower="{_num(limits.position_lower[index])}" upper="{_num(limits.position_upper[index])}" '
        f'effort="{_num(spec.effort)}" velocity="{_num(spec.velocity)}"/></joint>\n'
    )


def _bracket_inertia(mass: float) -> tuple[float, ...]:
    # HEBI's URDF uses a 60 mm sphere as placeholder bracket inertia: 0.4 m r².
    i = 0.4 * mass * 0.06**2
    return (i, i, i, 0.0, 0.0, 0.0)


def _tube_inertia() -> tuple[float, ...]:
    # HEBI's URDF rod: about the tube axis m r²/2, across it m (L² + 6 r²)/12, with r = 20 mm.
    r = 0.02
    return (LINK_MASS * r**2 / 2, LINK_MASS * (LINK_EXTENSION**2 + 6 * r**2) / 12,
            LINK_MASS * (LINK_EXTENSION**2 + 6 * r**2) / 12, 0.0, 0.0, 0.0)  # fmt: skip


def _housing(index: int) -> str:
    spec = ACTUATORS[index]
    return _inertial(spec.mass, spec.com, spec.inertia) + _box(spec.box_center, spec.box_half)


def _bracket(bracket: dict, half: Vec) -> str:
    com = bracket["com"]
    return _inertial(bracket["mass"], com, _bracket_inertia(bracket["mass"])) + _box(com, half)


def _prismatic(name: str, parent: str, child: str, xyz: Vec, axis: Vec) -> str:
    g = a2085.GRIPPER
    return (
        f'  <joint name="{name}" type="prismatic"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{_fmt(xyz)}" rpy="0 0 0"/><axis xyz="{_fmt(axis)}"/>'
        f'<limit lower="{_num(g.closed_m)}" upper="{_num(g.open_m)}" effort="{_num(g.force_n)}" '
        f'velocity="{_num(g.speed_mps)}"/></joint>\n'
    )


def _box_inertia(mass: float, size: Vec) -> tuple[float, ...]:
    x, y, z = size
    return (
        mass * (y * y + z * z) / 12,
        mass * (x * x + z * z) / 12,
        mass * (x * x + y * y) / 12,
        0.0,
        0.0,
        0.0,
    )


def _gripper() -> list[str]:
    """The parallel gripper on the flange (robots.a2085.GRIPPER_*): its housing, and two fingers whose
    inner faces sit on their prismatic joints, closing along ∓y."""
    housing, finger = a2085.GRIPPER_HOUSING_SIZE, a2085.GRIPPER_FINGER_SIZE
    centre = (0.0, 0.0, housing[2] / 2)
    body = _inertial(a2085.GRIPPER_HOUSING_MASS, centre, _box_inertia(a2085.GRIPPER_HOUSING_MASS, housing))
    body += _box(centre, [h / 2 for h in housing])
    parts = [
        _fixed("gripper_mount", a2085.EE_FRAME, "gripper_housing", (0, 0, a2085.GRIPPER_MOUNT_Z)),
        _link("gripper_housing", body),
    ]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        offset = (0.0, sign * finger[1] / 2, finger[2] / 2)
        inertia = _inertial(
            a2085.GRIPPER_FINGER_MASS, offset, _box_inertia(a2085.GRIPPER_FINGER_MASS, finger)
        )
        parts.append(_link(f"finger_{side}", inertia + _box(offset, [f / 2 for f in finger])))
        parts.append(
            _prismatic(
                f"finger_{side}_joint", "gripper_housing", f"finger_{side}", (0, 0, housing[2]), (0, sign, 0)
            )
        )
    tool = a2085.GRIPPER_TOOL_Z - a2085.GRIPPER_MOUNT_Z
    parts.append(_fixed("tool_mount", "gripper_housing", a2085.TOOL_FRAME, (0, 0, tool)))
    return parts


def generate(gripper: bool = False) -> str:
    """The A-2085-06 URDF as text: the ball on its flange, or (``gripper``) the parallel gripper."""
    quarter = (math.pi / 2, 0, 0)  # brackets turn the next module by +π/2 about x
    flip = (math.pi, 0, 0)  # a link with twist π
    tube = _inertial(LINK_MASS, (LINK_EXTENSION / 2, 0, 0.02), _tube_inertia()) + _tube(LINK_EXTENSION)
    heavy_half = (0.0375, 0.0175, 0.0375)
    light_half = (0.0375, 0.0215, 0.02)
    parts = [
        '<?xml version="1.0"?>\n',
        "<!-- Generated by `python -m robots.a2085_urdf` from robots/a2085.py. Do not edit by hand. -->\n",
        '<robot name="A-2085-06">\n',
        _link("base_link", _housing(0)),
        _revolute(0, "base_link", "J1_output"),
        _link("J1_output", _bracket(HEAVY_BRACKET, heavy_half)),
        _fixed("J2_mount", "J1_output", "J2_housing", HEAVY_BRACKET["output"], quarter),
        _link("J2_housing", _housing(1)),
        _revolute(1, "J2_housing", "link_1"),
        _link("link_1", tube),
        _fixed("J3_mount", "link_1", "J3_housing", (LINK_EXTENSION, 0, 0), flip),
        _link("J3_housing", _housing(2)),
        _revolute(2, "J3_housing", "link_2"),
        _link("link_2", tube),
        _fixed("J4_mount", "link_2", "J4_housing", (LINK_EXTENSION, 0, 0), flip),
        _link("J4_housing", _housing(3)),
        _revolute(3, "J4_housing", "J4_output"),
        _link("J4_output", _bracket(LIGHT_BRACKET, light_half)),
        _fixed("J5_mount", "J4_output", "J5_housing", LIGHT_BRACKET["output"], quarter),
        _link("J5_housing", _housing(4)),
        _revolute(4, "J5_housing", "J5_output"),
        _link("J5_output", _bracket(LIGHT_BRACKET, light_half)),
        _fixed("J6_mount", "J5_output", "J6_housing", LIGHT_BRACKET["output"], quarter),
        _link("J6_housing", _housing(5)),
        _revolute(5, "J6_housing", a2085.EE_FRAME),
        # HEBI's default end effector: massless, output = the J6 output frame.
        _link(a2085.EE_FRAME),
        *(
            _gripper()
            if gripper
            else [_fixed("tool_mount", a2085.EE_FRAME, a2085.TOOL_FRAME, (0, 0, a2085.TOOL_TIP_OFFSET))]
        ),
        _link(
            a2085.TOOL_FRAME,
            _sphere((0, 0, 0), a2085.GRIPPER_TOOL_RADIUS if gripper else a2085.TOOL_TIP_RADIUS),
        ),
        "</robot>\n",
    ]
    return "".join(parts)


def main() -> None:
    for path, gripper in ((a2085.URDF_PATH, False), (a2085.GRIPPER_URDF_PATH, True)):
        path.write_text(generate(gripper))
        print(f"wrote {path}")


if __name__ == "__main__":
    main()

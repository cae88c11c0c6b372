"""Arms from their descriptions: a URDF with its SRDF, and a data file ``robots/data/<name>.json``.

The URDF gives the links, joints, inertias and limits; the SRDF the link pairs that never collide and
named joint states; the data file what neither says (:class:`robots.arms.spec.ArmSpec`): which joints the
controller drives, the home pose (a list, or ``"home_state"``, a group state of the SRDF), the flange
and the tool sphere, the joints' acceleration and jerk limits, the drive's armature and damping, the
effort sensing, the actuation delay, the gripper, and controller settings. Data file keys::

    {"name", "label",                                   # the arm's name and its dataset robot_type
     "description": {"package": "example-robot-data",   # where the files live (an installed package)
                     "urdf": "robots/…/x.urdf", "srdf": "robots/…/x.srdf"},
     "joints": [...], "home": [...] | "home_state": "default",
     "ee_frame": "flange link", "tool": {"parent": "link", "xyz": [x, y, z], "radius": r},
     "limits": {"acceleration": [...], "jerk": [...]},
     "drive": {"armature": [...], "damping": [...]},    # used where the URDF has none (0 counts as none)
     "effort_sensing": {"kind": "torque_sensor" | "current", "resolution_nm": [...], "noise_nm": [...],
                        "gain_error": g},
     "actuation_delay_ms": d, "gripper": {...GripperSpec fields}, "controller": {...settings}}

One text, :attr:`ArmSpec.urdf`, is what both Pinocchio and MuJoCo load: the URDF with its
``package://`` paths made absolute and a ``tool_tip`` link (the tool sphere) fixed where the data file
puts it, every collision mesh replaced by its enclosing box (:mod:`robots.arms.hulls`: the IK's dampers
work on primitives). Pinocchio's model is then reduced to
the driven joints, the gripper's fingers locked open.

An arm the controller cannot drive is refused in one line naming the arm and the link or joint: a
driven joint without an effort limit, or a moving link without an inertia (a URDF drawn for display).
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from importlib import metadata, resources
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from robots.arms.hulls import box_urdf, enclosing_box, stl_vertices
from robots.arms.spec import ArmSpec, GripperSpec
from robots.arms.springs import SpringSpec, torque_sensor

#: The tool link appended to every described arm.
TOOL_LINK = "tool_tip"
PACKAGE_PREFIX = "package://"


class DescriptionError(ValueError):
    """An arm description that the controller cannot drive, or a data file that breaks its format (one
    line; :func:`robots.model.load_robot` passes it on as a ConfigurationError)."""


def data_file(name: str) -> Path:
    """``robots/data/<name>.json``."""
    return Path(str(resources.files("robots").joinpath("data", f"{name}.json")))


def described_arms() -> tuple[str, ...]:
    """The names of the arms that have a data file with a description."""
    folder = Path(str(resources.files("robots").joinpath("data")))
    return tuple(sorted(p.stem for p in folder.glob("*.json") if "description" in json.loads(p.read_text())))


def package_root(package: str) -> Path:
    """The share folder of an installed description package (example-robot-data's cmeel prefix)."""
    if package != "example-robot-data":
        raise DescriptionError(f"description package {package!r} is not known (example-robot-data is)")
    try:
        distribution = metadata.distribution(package)
    except metadata.PackageNotFoundError:
        raise DescriptionError(f"the arm descriptions need {package}: pip install {package}") from None
    return Path(str(distribution.locate_file(f"cmeel.prefix/share/{package}"))).resolve()


def resolve_packages(text: str, root: Path, package: str) -> str:
    """``text`` with ``package://<package>/`` made ``<root>/``, absolute paths both loaders read."""
    return text.replace(f"{PACKAGE_PREFIX}{package}/", f"{root}/")


def _vector(data: dict[str, Any], key: str, n: int, name: str) -> tuple[float, ...]:
    value = data.get(key)
    if not isinstance(value, list) or len(value) != n or not all(_finite(v) for v in value):
        raise DescriptionError(f"arm {name!r}: {key} must be a list of {n} finite numbers, got {value!r}")
    return tuple(float(v) for v in value)


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def check_drivable(urdf: ET.Element, joints: tuple[str, ...], name: str) -> None:
    """Refuse (one line) a driven joint without a positive effort limit or a link it moves without a
    positive mass: the torque layer saturates at the first and computes its dynamics from the second."""
    by_name = {j.get("name"): j for j in urdf.findall("joint")}
    links = {link.get("name"): link for link in urdf.findall("link")}
    for joint_name in joints:
        joint = by_name.get(joint_name)
        if joint is None:
            raise DescriptionError(f"arm {name!r}: the URDF has no joint {joint_name!r}")
        limit = joint.find("limit")
        effort = float(limit.get("effort", "0")) if limit is not None else 0.0
        if not effort > 0:
            raise DescriptionError(f"arm {name!r}: joint {joint_name!r} has no effort limit in its URDF")
        child = joint.find("child").get("link")
        inertial = links[child].find("inertial")
        mass = inertial.find("mass") if inertial is not None else None
        if mass is None or not float(mass.get("value", "0")) > 0:
            raise DescriptionError(f"arm {name!r}: link {child!r} has no inertia in its URDF")


def with_tool(text: str, parent: str, xyz: tuple[float, ...], radius: float) -> str:
    """The URDF ``text`` with the tool link: a sphere of ``radius`` fixed at ``xyz`` in ``parent``."""
    tool = (
        f'  <link name="{TOOL_LINK}"><collision><geometry><sphere radius="{radius!r}"/></geometry>'
        f"</collision></link>\n"
        f'  <joint name="{TOOL_LINK}_mount" type="fixed"><parent link="{parent}"/>'
        f'<child link="{TOOL_LINK}"/><origin xyz="{" ".join(repr(v) for v in xyz)}" rpy="0 0 0"/></joint>\n'
    )
    end = text.rindex("</robot>")
    return text[:end] + tool + text[end:]


def meshes_as_boxes(urdf: ET.Element) -> None:
    """Replace every mesh ``<collision>`` of ``urdf`` (in place) by its enclosing box
    (:mod:`robots.arms.hulls`), in the link's frame: the mesh's scale and origin applied first."""
    for link in urdf.findall("link"):
        for collision in list(link.findall("collision")):
            mesh = collision.find("geometry/mesh")
            if mesh is None:
                continue
            scale = np.array([float(v) for v in mesh.get("scale", "1 1 1").split()])
            origin = collision.find("origin")
            xyz = np.array(
                [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
            )
            rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
            box = enclosing_box(stl_vertices(Path(mesh.get("filename"))) * scale)
            link.remove(collision)
            link.append(ET.fromstring(box_urdf(box, pin.rpy.rpyToMatrix(*rpy), xyz)))


def srdf_state(srdf: ET.Element, state: str, joints: tuple[str, ...], name: str) -> tuple[float, ...]:
    """The driven joints' values in the SRDF's group state ``state``."""
    for element in srdf.findall("group_state"):
        if element.get("name") == state:
            values = {j.get("name"): float(j.get("value")) for j in element.findall("joint")}
            missing = [j for j in joints if j not in values]
            if missing:
                raise DescriptionError(f"arm {name!r}: SRDF state {state!r} lacks {', '.join(missing)}")
            return tuple(values[j] for j in joints)
    raise DescriptionError(f"arm {name!r}: the SRDF has no group_state {state!r}")


def disabled_pairs(srdf: ET.Element) -> frozenset[frozenset[str]]:
    """The SRDF's ``disable_collisions`` link pairs."""
    return frozenset(frozenset((e.get("link1"), e.get("link2"))) for e in srdf.findall("disable_collisions"))


def _springs(block: Any, effort: np.ndarray, name: str) -> tuple[SpringSpec, ...]:
    """Each joint's effort sensing (module docstring): a link-side torque sensor, or a torque estimated
    from the motor current, which the drive reports link-side once its friction model is taken out —
    to the twin both are a linear reading of the link torque, the current's noisier and less calibrated."""
    if not isinstance(block, dict) or block.get("kind") not in ("torque_sensor", "current"):
        raise DescriptionError(f"arm {name!r}: effort_sensing.kind must be torque_sensor or current")
    n = len(effort)
    resolution = _vector(block, "resolution_nm", n, name)
    noise = _vector(block, "noise_nm", n, name)
    gain = block.get("gain_error")
    if not (_finite(gain) and 0 <= gain < 1):
        raise DescriptionError(f"arm {name!r}: effort_sensing.gain_error must be in [0, 1), got {gain!r}")
    rows = zip(effort, resolution, noise, strict=True)
    return tuple(torque_sensor(float(e), r, float(gain), s) for e, r, s in rows)


def urdf_file(name: str) -> Path:
    """The arm ``name``'s URDF file as its description package ships it (:attr:`ArmSpec.urdf` is its text
    with the package paths resolved, the meshes as boxes and the tool added)."""
    described = json.loads(data_file(name).read_text())["description"]
    return package_root(described["package"]) / described["urdf"]


def load_spec(name: str) -> tuple[ArmSpec, dict[str, Any]]:
    """The arm ``name``'s spec from its data file and description, and the data file's ``limits``."""
    path = data_file(name)
    if not path.is_file():
        raise DescriptionError(f"no arm data file {path}")
    data = json.loads(path.read_text())
    described = data["description"]
    package = described["package"]
    root = package_root(package)
    urdf_text = resolve_packages((root / described["urdf"]).read_text(), root, package)
    srdf = ET.fromstring((root / described["srdf"]).read_text())
    joints = tuple(data["joints"])
    urdf = ET.fromstring(urdf_text)
    check_drivable(urdf, joints, name)
    meshes_as_boxes(urdf)
    urdf_text = ET.tostring(urdf, encoding="unicode")
    by_name = {j.get("name"): j for j in urdf.findall("joint")}
    effort = np.array([float(by_name[j].find("limit").get("effort")) for j in joints])
    tool = data["tool"]
    text = with_tool(urdf_text, tool["parent"], tuple(tool["xyz"]), float(tool["radius"]))
    home = srdf_state(srdf, data["home_state"], joints, name) if "home_state" in data else None
    home = home if home is not None else _vector(data, "home", len(joints), name)
    drive = data["drive"]
    described_damping = []
    for joint in joints:
        dynamics = by_name[joint].find("dynamics")
        described_damping.append(float(dynamics.get("damping", "0")) if dynamics is not None else 0.0)
    assumed = _vector(drive, "damping", len(joints), name)
    damping = tuple(d if d > 0 else a for d, a in zip(described_damping, assumed, strict=True))
    gripper = (
        GripperSpec(**{**data["gripper"], "joints": tuple(data["gripper"]["joints"])})
        if data.get("gripper")
        else None
    )
    spec = ArmSpec(
        name=data["name"],
        label=data["label"],
        joint_names=joints,
        home=home,
        ee_frame=data["ee_frame"],
        tool_frame=TOOL_LINK,
        tool_radius=float(tool["radius"]),
        urdf=text,
        armature=_vector(drive, "armature", len(joints), name),
        damping=damping,
        springs=_springs(data["effort_sensing"], effort, name),
        actuation_delay_s=1e-3 * float(data["actuation_delay_ms"]),
        gripper=gripper,
        disabled_pairs=disabled_pairs(srdf),
        controller=data.get("controller", {}),
    )
    return spec, data["limits"]


def reduced_model(spec: ArmSpec) -> tuple[pin.Model, pin.GeometryModel]:
    """Pinocchio's model of ``spec.urdf`` reduced to the driven joints (the fingers locked open) and its
    collision model, meshes as their convex hulls."""
    full = pin.buildModelFromXML(spec.urdf)
    geometry = pin.buildGeomFromUrdfString(full, spec.urdf, pin.COLLISION)
    keep = set(spec.joint_names)
    lock_ids = [i for i in range(1, full.njoints) if full.names[i] not in keep]
    q = pin.neutral(full)
    if spec.gripper is not None:
        for joint in spec.gripper.joints:
            if full.existJointName(joint):
                q[full.joints[full.getJointId(joint)].idx_q] = spec.gripper.open_m
    model, geometry = pin.buildReducedModel(full, geometry, lock_ids, q)
    order = tuple(model.names[1:])
    if order != spec.joint_names:
        raise DescriptionError(f"arm {spec.name!r}: joints must be listed in the URDF's order {order}")
    return model, geometry

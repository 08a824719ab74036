"""URDF of an arm's link side (`testbed compile --urdf`), for ROS tools and pinocchio.

The arm's plane is URDF's x-z plane with gravity along -z (ROS's convention): a link
frame sits on its joint axis, the link hangs along -z at q = 0, and every joint turns
about -y, so that a positive q swings the link towards +x as in testbed's model
(testbed's plane is x-y with gravity along -y; x is the same, testbed's y is URDF's z).

Each URDF link lumps what moves rigidly with the link in the link-side dynamics: the
link (mass L_m at L_cm, inertia L - L_m L_cm^2 about its centre of mass), the next
joint's module masses at their places on it, the next joint's drive-train bodies'
inertias about the next axis (they are carried by this link), and the payload on the
last link.  The drive trains' own rates are not in a URDF; the link-side block of
testbed's mass matrix, its Coriolis and gravity terms are what a URDF reproduces.
Only the in-plane inertia (about y) is known; i_xx is set equal to it and i_zz to
1e-6 kg m^2 (a slender link), which planar motion never sees.
"""

from __future__ import annotations

import math
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from testbed.errors import RequestError
from testbed.model import CasadiModel

SLENDER = 1e-6


def link_inertials(model: CasadiModel, p: np.ndarray | None = None) -> list[dict]:
    """Per joint: mass, centre of mass distance along the link, inertia about the CoM (in-plane).

    >>> [round(l["mass"], 3) for l in link_inertials(model)]       # doctest: +SKIP
    [2.6, 0.7]
    """
    arm = model.options.get("arm")
    if not arm:
        raise RequestError(f"{model.name} is a single joint, not an arm; --urdf needs `joint` lines")
    val = dict(zip(model.param_names, model.p0() if p is None else p))
    inertia = {b.name: sum(val[part] for part in b.parts) for b in model.bodies}
    joints = arm["joints"]
    out = []
    for ji, j in enumerate(joints):
        length = val[j["length"]]
        parts = []  # (mass, distance from the axis, own inertia about its CoM)
        J_link = inertia[j["link_body"]]
        m_c2 = sum(val[m] * val[c] ** 2 for m, c in j["link_masses"])
        for m, c in j["link_masses"]:
            parts.append((val[m], val[c], 0.0))
        parts.append((0.0, 0.0, J_link - m_c2))
        if ji + 1 < len(joints):
            nxt = joints[ji + 1]
            for m, off in nxt["module_masses"]:
                parts.append((val[m], length - val[off], 0.0))
            for name in nxt["drive_bodies"]:
                parts.append((0.0, length, inertia[name]))
        else:
            parts.append((val["arm.payload"], length, 0.0))
        mass = sum(m for m, _, _ in parts)
        com = sum(m * r for m, r, _ in parts) / mass if mass > 0 else 0.0
        izz = sum(i + m * (r - com) ** 2 for m, r, i in parts)
        out.append({"joint": j["name"], "mass": mass, "com": com, "inertia": izz, "length": length,
                    "mount": j["mount"]})
    return out


def to_urdf(model: CasadiModel, p: np.ndarray | None = None) -> str:
    """The arm's link side as URDF text.

    >>> print(to_urdf(model)[:40])                                  # doctest: +SKIP
    <?xml version="1.0"?>
    <robot name="arm2_bsa">
    """
    links = link_inertials(model, p)
    name = Path(model.name).stem or "arm"
    val = dict(zip(model.param_names, model.p0() if p is None else p))
    joints = model.options["arm"]["joints"]
    out = ['<?xml version="1.0"?>', f"<robot name={quoteattr(name)}>",
           "  <!-- written by testbed (compile, urdf option): the link side of the arm (see testbed/report/urdf.py) -->",
           '  <link name="base"/>']
    parent = "base"
    for k, (link, j) in enumerate(zip(links, joints)):
        origin = "0 0 0" if k == 0 else f"0 0 {-links[k - 1]['length']:.17g}"
        u_key = j.get("u_limit")
        vel = val[u_key] if u_key else 10.0
        child = f"{link['joint']}_link"
        out += [
            f'  <joint name={quoteattr(link["joint"])} type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="{child}"/>',
            f'    <origin xyz="{origin}" rpy="0 0 0"/>',
            '    <axis xyz="0 -1 0"/>',
            f'    <limit lower="{-math.pi:.17g}" upper="{math.pi:.17g}" effort="100" velocity="{max(vel, 1e-3) * 10:.17g}"/>',
            "  </joint>",
            f"  <link name={quoteattr(child)}>",
            "    <inertial>",
            f'      <origin xyz="0 0 {-link["com"]:.17g}" rpy="0 0 0"/>',
            f'      <mass value="{link["mass"]:.17g}"/>',
            f'      <inertia ixx="{link["inertia"]:.17g}" ixy="0" ixz="0" iyy="{link["inertia"]:.17g}" iyz="0" '
            f'izz="{SLENDER:.17g}"/>',
            "    </inertial>",
            "    <visual>",
            f'      <origin xyz="0 0 {-link["length"] / 2:.17g}" rpy="0 0 0"/>',
            f'      <geometry><cylinder radius="0.01" length="{link["length"]:.17g}"/></geometry>',
            "    </visual>",
            "  </link>",
        ]
        parent = child
    out.append("</robot>")
    return "\n".join(out) + "\n"


def write_urdf(model: CasadiModel, path: str | Path, p: np.ndarray | None = None) -> Path:
    """Write `to_urdf` to `path`."""
    path = Path(path)
    path.write_text(to_urdf(model, p))
    return path

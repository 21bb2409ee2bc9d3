"""Export the built model as an OpenSim 4 ``.osim`` file (DESIGN.md section 1).

The file is written with :mod:`xml.etree.ElementTree`; this module never imports ``opensim``
(OpenSim's Python package bundles its own libcasadi, which clashes with the ``casadi`` package
in one process). ``tests/opensim_oracle.py`` loads the exported file in a separate process and
the tests hold OpenSim's kinematics and inverse dynamics against the Pinocchio model.
Over 400 lines because the writer follows OpenSim's schema element by element (bodies, joints, coordinates,
contact geometry, actuators); each part is one short function.

Mapping
-------
- One OpenSim ``Body`` per *primary* segment (``Segment.welded_to is None``). Its body frame is
  the frame of the Pinocchio joint that carries it (the last joint of its chain); the segment's
  mass properties are re-expressed in that frame.
- One ``CustomJoint`` per primary segment, whose coordinates are the consecutive 1-DOF Pinocchio
  joints between the parent body and this one (pelvis 6, hip 3, knee 1, lumbar 3, shoulder 3,
  elbow 2, wrist 2). OpenSim's ``SpatialTransform`` applies the translations along parent-frame
  axes, then the rotations as a body-fixed sequence, which is exactly a Pinocchio chain of
  prismatic joints followed by revolute joints with identity placements in between. The
  chain's first joint placement becomes the joint's parent offset frame. Unused transform axes
  get ``Constant 0`` functions and are completed to a linearly independent set.
- Rigidly attached segments (orthosis links, foot, crutch) become their own bodies with a
  ``WeldJoint`` to their parent segment, offset by their placement.
- Named points become ``Marker`` s on the body carried by their joint; each massive body gets an
  ellipsoid of equivalent inertia at its centre of mass for display.

Generalized forces are conjugate to the coordinate rates in both programs (OpenSim's
``CustomJoint`` mobilities are the coordinate rates), so OpenSim's inverse dynamics of the
exported file equals ``CrutchModel.inverse_dynamics`` coordinate by coordinate.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

if TYPE_CHECKING:  # pragma: no cover
    from .crutch_model import CrutchModel, Segment

__all__ = ["COORDINATE_RANGES", "OsimBody", "coordinate_range", "osim_structure", "write_osim"]

_OSIM_VERSION = "40000"  # OpenSim 4.0 document format, read by every 4.x release

#: Default coordinate ranges (rad for rotations, m for translations), keyed by the coordinate
#: name without its side suffix. Anatomical positive directions are the same on both sides
#: (the left side uses negated axes). Values after gait2392 / Rajagopal et al. (2016), with the
#: knee positive in flexion as in this model. Ranges are informative only: coordinates are not
#: clamped.
COORDINATE_RANGES: dict[str, tuple[float, float]] = {
    "pelvis_tilt": (-math.pi / 2, math.pi / 2),
    "pelvis_list": (-math.pi / 2, math.pi / 2),
    "pelvis_rotation": (-math.pi / 2, math.pi / 2),
    "pelvis_tx": (-10.0, 10.0),
    "pelvis_ty": (-1.0, 2.0),
    "pelvis_tz": (-5.0, 5.0),
    "hip_flexion": (math.radians(-30), math.radians(120)),
    "hip_adduction": (math.radians(-50), math.radians(30)),
    "hip_rotation": (math.radians(-40), math.radians(40)),
    "knee_angle": (math.radians(-10), math.radians(120)),
    "lumbar_extension": (-math.pi / 2, math.pi / 2),
    "lumbar_bending": (-math.pi / 2, math.pi / 2),
    "lumbar_rotation": (-math.pi / 2, math.pi / 2),
    "arm_flex": (math.radians(-90), math.radians(180)),
    "arm_add": (math.radians(-120), math.radians(90)),
    "arm_rot": (math.radians(-90), math.radians(90)),
    "elbow_flex": (math.radians(0), math.radians(150)),
    "pro_sup": (math.radians(-90), math.radians(90)),
    "wrist_flex": (math.radians(-70), math.radians(70)),
    "wrist_dev": (math.radians(-25), math.radians(35)),
}

# Conventional OpenSim joint names for the primary segments (side suffix added).
_JOINT_NAMES = {"pelvis": "ground_pelvis", "thigh": "hip", "shank": "knee", "torso": "back",
                "upper_arm": "shoulder", "forearm": "elbow", "hand": "wrist"}


def coordinate_range(name: str, revolute: bool) -> tuple[float, float]:
    """Default range of a coordinate: ``COORDINATE_RANGES`` by base name, else +-pi or +-10 m."""
    base = name[:-2] if name.endswith(("_r", "_l")) else name
    if name in COORDINATE_RANGES:
        return COORDINATE_RANGES[name]
    if base in COORDINATE_RANGES:
        return COORDINATE_RANGES[base]
    return (-math.pi, math.pi) if revolute else (-10.0, 10.0)


# ----- structure: which Pinocchio joints become which OpenSim joints --------------------------

@dataclass
class _ChainJoint:
    name: str           # coordinate name (= Pinocchio joint name)
    revolute: bool
    axis: np.ndarray    # unit axis in the joint frame


@dataclass
class OsimBody:
    """One OpenSim body of the export and the joint that connects it to its parent.

    ``parent`` is the parent body name (``"ground"`` for the pelvis). For a primary body the
    joint is a ``CustomJoint`` over ``chain`` (Pinocchio joints, top to bottom) and
    ``offset`` is the placement of the chain's first joint in the parent body frame; for a
    welded body ``chain`` is empty and ``offset`` is the segment placement in the parent body
    frame. ``pin_joint`` is the Pinocchio joint whose frame, composed with ``frame_in_joint``,
    is the body frame.
    """

    name: str
    parent: str
    joint_name: str
    pin_joint: str
    frame_in_joint: pin.SE3
    offset: pin.SE3
    mass: float
    com: np.ndarray              # in the body frame
    inertia: np.ndarray          # 3x3 about the CoM, body frame
    chain: list[_ChainJoint] = field(default_factory=list)

    @property
    def welded(self) -> bool:
        """True for a body rigidly attached to its parent (WeldJoint)."""
        return not self.chain


def _joint_motion(model: pin.Model, jid: int) -> _ChainJoint:
    joint = model.joints[jid]
    if joint.nq != 1 or joint.nv != 1:
        raise ValueError(f"joint {model.names[jid]!r} is not 1-DOF; the OpenSim export needs 1-DOF joints")
    jdata = joint.createData()
    joint.calc(jdata, np.zeros(1))
    s = np.asarray(jdata.S).reshape(6)
    revolute = bool(np.linalg.norm(s[3:]) > 0.5)
    axis = s[3:] if revolute else s[:3]
    if not (revolute or np.linalg.norm(s[3:]) < 1e-12) or abs(np.linalg.norm(axis) - 1.0) > 1e-12:
        raise ValueError(f"joint {model.names[jid]!r} is neither a pure revolute nor a pure prismatic joint")
    return _ChainJoint(model.names[jid], revolute, axis.copy())


def _body_name_map(model: "CrutchModel") -> dict[str, "Segment"]:
    """Pinocchio joint name -> the primary segment it carries."""
    carried: dict[str, Segment] = {}
    for seg in model.segments:
        if seg.welded_to is None:
            if seg.joint in carried:
                raise ValueError(f"joint {seg.joint!r} carries two primary segments "
                                 f"({carried[seg.joint].name!r}, {seg.name!r}); weld one to the other")
            carried[seg.joint] = seg
    return carried


def _joint_name(body: str, parent: str) -> str:
    side = body[-2:] if body.endswith(("_r", "_l")) else ""
    base = body[: -2] if side else body
    return _JOINT_NAMES[base] + side if base in _JOINT_NAMES else f"{parent}_{body}"


def osim_structure(model: "CrutchModel") -> list[OsimBody]:
    """The bodies and joints of the export, parents before children (primary bodies in tree order)."""
    pm = model.pin
    carried = _body_name_map(model)
    seg_by_name = {s.name: s for s in model.segments}
    body_of_joint: dict[int, str] = {pm.getJointId(j): s.name for j, s in carried.items()}
    in_chain: set[int] = set()
    bodies: list[OsimBody] = []
    # Primary bodies in Pinocchio tree order (parents have smaller ids).
    for jid in sorted(body_of_joint):
        seg = carried[pm.names[jid]]
        ids = [jid]
        while pm.parents[ids[-1]] != 0 and pm.parents[ids[-1]] not in body_of_joint:
            ids.append(pm.parents[ids[-1]])
        ids.reverse()
        parent_id = pm.parents[ids[0]]
        parent = "ground" if parent_id == 0 else body_of_joint[parent_id]
        for k, i in enumerate(ids):
            if k > 0 and not pm.jointPlacements[i].isIdentity(1e-14):
                raise ValueError(f"joint {pm.names[i]!r} has a non-identity placement inside the chain "
                                 f"of {seg.name!r}; the OpenSim export cannot represent it")
            if i in in_chain:
                raise ValueError(f"joint {pm.names[i]!r} belongs to two chains")
            in_chain.add(i)
        chain = [_joint_motion(pm, i) for i in ids]
        kinds = [c.revolute for c in chain]
        if kinds != sorted(kinds) or sum(kinds) > 3 or len(kinds) - sum(kinds) > 3:
            raise ValueError(f"the chain of {seg.name!r} ({[c.name for c in chain]}) is not up to three "
                             "translations followed by up to three rotations")
        # Body frame = joint frame; re-express the segment's mass properties in it.
        R, p = seg.placement.rotation, seg.placement.translation
        inertia = seg.inertia
        bodies.append(OsimBody(
            name=seg.name, parent=parent, joint_name=_joint_name(seg.name, parent), pin_joint=seg.joint,
            frame_in_joint=pin.SE3.Identity(), offset=pm.jointPlacements[ids[0]].copy(),
            mass=float(inertia.mass), com=p + R @ np.asarray(inertia.lever),
            inertia=R @ np.asarray(inertia.inertia) @ R.T, chain=chain))
    # Massless joints that are not in any chain would be lost: refuse them.
    for i in range(1, pm.njoints):
        if i not in in_chain:
            raise ValueError(f"joint {pm.names[i]!r} carries no segment and leads to none")
    # Welded bodies, each after its parent.
    primary = {b.name: b for b in bodies}
    pending = [s for s in model.segments if s.welded_to is not None]
    placed = dict(primary)
    while pending:
        progress = False
        for seg in list(pending):
            if seg.welded_to not in placed:
                if seg.welded_to not in seg_by_name:
                    raise ValueError(f"segment {seg.name!r} is welded to unknown segment {seg.welded_to!r}")
                continue
            parent = placed[seg.welded_to]
            if parent.pin_joint != seg.joint:
                raise ValueError(f"segment {seg.name!r} is welded to {seg.welded_to!r} but carried by joint "
                                 f"{seg.joint!r}, not {parent.pin_joint!r}")
            offset = parent.frame_in_joint.actInv(seg.placement)
            body = OsimBody(
                name=seg.name, parent=parent.name, joint_name=f"{parent.name}_{seg.name}_weld",
                pin_joint=seg.joint, frame_in_joint=seg.placement.copy(), offset=offset,
                mass=float(seg.inertia.mass), com=np.asarray(seg.inertia.lever).copy(),
                inertia=np.asarray(seg.inertia.inertia).copy())
            bodies.append(body)
            placed[seg.name] = body
            pending.remove(seg)
            progress = True
        if not progress:
            raise ValueError(f"welded segments form a cycle: {[s.name for s in pending]}")
    return bodies


# ----- XML helpers ----------------------------------------------------------------------------

def _fmt(x: float) -> str:
    return repr(float(x)) if x != 0.0 else "0"


def _vec(values) -> str:
    return " ".join(_fmt(v) for v in np.asarray(values, dtype=float).reshape(-1))


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrib: str) -> ET.Element:
    el = ET.SubElement(parent, tag, attrib)
    if text is not None:
        el.text = text
    return el


def _xyz_body_fixed(R: np.ndarray) -> np.ndarray:
    """Angles (a, b, c) with R = Rx(a) Ry(b) Rz(c): OpenSim's frame orientation convention."""
    b = math.asin(max(-1.0, min(1.0, R[0, 2])))
    if abs(R[0, 2]) < 1.0 - 1e-12:
        a = math.atan2(-R[1, 2], R[2, 2])
        c = math.atan2(-R[0, 1], R[0, 0])
    else:  # gimbal lock: put everything in a
        a = math.atan2(R[2, 1], R[1, 1])
        c = 0.0
    return np.array([a, b, c])


def _offset_frame(parent: ET.Element, name: str, socket_parent: str, placement: pin.SE3) -> ET.Element:
    frame = _sub(parent, "PhysicalOffsetFrame", name=name)
    _sub(frame, "socket_parent", socket_parent)
    _sub(frame, "translation", _vec(placement.translation))
    _sub(frame, "orientation", _vec(_xyz_body_fixed(placement.rotation)))
    return frame


def _complete_axes(used: list[np.ndarray]) -> list[np.ndarray]:
    """Complete up to three axes with unit vectors of x, y, z to a linearly independent triple."""
    axes = [np.asarray(a, dtype=float) for a in used]
    for e in np.eye(3):
        if len(axes) == 3:
            break
        if np.linalg.matrix_rank(np.array(axes + [e]), tol=1e-9) == len(axes) + 1:
            axes.append(e)
    return axes


def _transform_axis(parent: ET.Element, name: str, axis: np.ndarray, coordinate: str | None) -> None:
    ta = _sub(parent, "TransformAxis", name=name)
    _sub(ta, "coordinates", coordinate or "")
    _sub(ta, "axis", _vec(axis))
    if coordinate is None:
        fn = _sub(ta, "Constant", name="function")
        _sub(fn, "value", "0")
    else:
        fn = _sub(ta, "LinearFunction", name="function")
        _sub(fn, "coefficients", "1 0")


def _ellipsoid_radii(mass: float, inertia: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Semi-axes and principal directions of the solid ellipsoid with this mass and inertia."""
    inertia = 0.5 * (inertia + inertia.T)
    off_diagonal = inertia - np.diag(np.diag(inertia))
    if np.abs(off_diagonal).max() <= 1e-12 * max(np.abs(inertia).max(), 1e-300):
        moments, axes = np.diag(inertia).copy(), np.eye(3)
    else:
        moments, axes = np.linalg.eigh(inertia)
        if np.linalg.det(axes) < 0:
            axes[:, 2] = -axes[:, 2]
    total = moments.sum()
    r2 = np.array([total / 2.0 - m for m in moments]) * 5.0 / mass  # I_x = m (b^2 + c^2) / 5
    return np.sqrt(np.clip(r2, 1e-6, None)), axes


# ----- the writer -----------------------------------------------------------------------------

def write_osim(model: "CrutchModel", path: str | os.PathLike, *, markers: bool = True,
               geometry: bool = True) -> None:
    """Write ``model`` as an OpenSim 4 ``.osim`` model file at ``path``.

    Coordinates carry the names of ``model.coordinates`` in the same order, default value 0,
    unclamped ranges from ``COORDINATE_RANGES``; rotations are in radians, gravity is the
    model's. ``markers`` adds one ``Marker`` per named point; ``geometry`` adds an ellipsoid of
    equivalent inertia at each body's centre of mass (display only).
    """
    bodies = osim_structure(model)
    coord_order = {c: k for k, c in enumerate(model.coordinates)}
    chain_names = [c.name for b in bodies for c in b.chain]
    if sorted(chain_names) != sorted(model.coordinates):
        raise ValueError("the Pinocchio joints and model.coordinates name different coordinates")

    subj = model.subject
    root = ET.Element("OpenSimDocument", Version=_OSIM_VERSION)
    mdl = _sub(root, "Model", name=f"kafo_tuner_{subj.sex}_{subj.mass_kg:g}kg_{subj.height_m:g}m")
    _sub(mdl, "credits", "Exported by kafo-tuner from its Pinocchio model. Segment parameters: "
                         "de Leva (1996), J Biomech 29(9):1223-1230.")
    _sub(mdl, "publications", "de Leva P (1996) Adjustments to Zatsiorsky-Seluyanov's segment inertia "
                              "parameters. J Biomech 29(9):1223-1230.")
    _sub(mdl, "length_units", "meters")
    _sub(mdl, "force_units", "N")
    _sub(mdl, "gravity", _vec(np.asarray(model.pin.gravity.linear)))
    _sub(mdl, "Ground", name="ground")

    body_set = _sub(mdl, "BodySet", name="bodyset")
    body_objs = _sub(body_set, "objects")
    for b in bodies:
        el = _sub(body_objs, "Body", name=b.name)
        _sub(el, "mass", _fmt(b.mass))
        _sub(el, "mass_center", _vec(b.com))
        I = b.inertia
        _sub(el, "inertia", _vec([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]))
        if geometry and b.mass > 0.0:
            radii, axes = _ellipsoid_radii(b.mass, I)
            comps = _sub(el, "components")
            frame = _offset_frame(comps, f"{b.name}_mass_center", "..", pin.SE3(axes, b.com))
            geo = _sub(frame, "attached_geometry")
            ell = _sub(geo, "Ellipsoid", name=f"{b.name}_ellipsoid")
            _sub(ell, "socket_frame", "..")
            appearance = _sub(ell, "Appearance")
            _sub(appearance, "opacity", "0.6")
            _sub(appearance, "color", "0.4 0.55 0.8" if not b.welded else "0.75 0.6 0.35")
            _sub(ell, "radii", _vec(radii))
    _sub(body_set, "groups")

    joint_set = _sub(mdl, "JointSet", name="jointset")
    joint_objs = _sub(joint_set, "objects")
    for b in bodies:
        parent_path = "/ground" if b.parent == "ground" else f"/bodyset/{b.parent}"
        if b.welded:
            j = _sub(joint_objs, "WeldJoint", name=b.joint_name)
        else:
            j = _sub(joint_objs, "CustomJoint", name=b.joint_name)
        _sub(j, "socket_parent_frame", f"{b.parent}_offset")
        _sub(j, "socket_child_frame", f"{b.name}_offset")
        if not b.welded:
            coords = _sub(j, "coordinates")
            for c in sorted(b.chain, key=lambda c: coord_order[c.name]):
                ce = _sub(coords, "Coordinate", name=c.name)
                _sub(ce, "default_value", "0")
                _sub(ce, "default_speed_value", "0")
                _sub(ce, "range", _vec(coordinate_range(c.name, c.revolute)))
                _sub(ce, "clamped", "false")
                _sub(ce, "locked", "false")
                _sub(ce, "prescribed", "false")
        frames = _sub(j, "frames")
        _offset_frame(frames, f"{b.parent}_offset", parent_path, b.offset)
        _offset_frame(frames, f"{b.name}_offset", f"/bodyset/{b.name}", pin.SE3.Identity())
        if not b.welded:
            st = _sub(j, "SpatialTransform")
            rot = [c for c in b.chain if c.revolute]
            tra = [c for c in b.chain if not c.revolute]
            rot_axes = _complete_axes([c.axis for c in rot])
            tra_axes = _complete_axes([c.axis for c in tra])
            for k in range(3):
                _transform_axis(st, f"rotation{k + 1}", rot_axes[k], rot[k].name if k < len(rot) else None)
            for k in range(3):
                _transform_axis(st, f"translation{k + 1}", tra_axes[k], tra[k].name if k < len(tra) else None)
    _sub(joint_set, "groups")

    for set_tag, name in (("ControllerSet", "controllerset"), ("ConstraintSet", "constraintset"),
                          ("ForceSet", "forceset")):
        s = _sub(mdl, set_tag, name=name)
        _sub(s, "objects")
        _sub(s, "groups")

    if markers and model.points:
        body_of_joint = {b.pin_joint: b for b in bodies if not b.welded}
        marker_set = _sub(mdl, "MarkerSet", name="markerset")
        marker_objs = _sub(marker_set, "objects")
        for pt in model.points.values():
            body = body_of_joint.get(pt.joint)
            if body is None:
                raise ValueError(f"point {pt.name!r} rides on joint {pt.joint!r}, which carries no body")
            mk = _sub(marker_objs, "Marker", name=pt.name)
            _sub(mk, "socket_parent_frame", f"/bodyset/{body.name}")
            _sub(mk, "location", _vec(body.frame_in_joint.actInv(np.asarray(pt.offset, dtype=float))))
            _sub(mk, "fixed", "true")
        _sub(marker_set, "groups")

    tree = ET.ElementTree(root)
    ET.indent(tree, space="\t")
    tree.write(os.fspath(path), encoding="UTF-8", xml_declaration=True)

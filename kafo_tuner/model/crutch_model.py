"""The subject-scaled crutch-orthosis model: a Pinocchio tree of 1-DOF joints, 31 coordinates.

Axes follow OpenSim (x forward, y up, z to the right). Each coordinate is one Pinocchio joint
named after it. The pelvis' ground translations come first in the Pinocchio chain (as in
OpenSim's pelvis joint), so Pinocchio's q order differs from ``CrutchModel.coordinates``; all
public methods take and return vectors in ``coordinates`` order.

Rigid attachments (crutch to hand, orthosis links to thigh and shank-foot, foot to shank) are
merged into the inertia of the joint that carries them; ``CrutchModel.segments`` keeps them
apart for the OpenSim export.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Iterable, Sequence

import numpy as np
import pinocchio as pin

from .anthropometry import SegmentParameters, joint_geometry, segment_parameters
from ..data import load_json
from .subject import Device, Subject

GRAVITY = np.array([0.0, -9.81, 0.0])
SIDES = ("r", "l")
WRENCH_BODIES = ("foot_r", "foot_l", "crutch_r", "crutch_l")

COORDINATES: tuple[str, ...] = (
    "pelvis_tilt", "pelvis_list", "pelvis_rotation", "pelvis_tx", "pelvis_ty", "pelvis_tz",
    "hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "knee_angle_r",
    "hip_flexion_l", "hip_adduction_l", "hip_rotation_l", "knee_angle_l",
    "lumbar_extension", "lumbar_bending", "lumbar_rotation",
    "arm_flex_r", "arm_add_r", "arm_rot_r", "elbow_flex_r", "pro_sup_r", "wrist_flex_r", "wrist_dev_r",
    "arm_flex_l", "arm_add_l", "arm_rot_l", "elbow_flex_l", "pro_sup_l", "wrist_flex_l", "wrist_dev_l",
)
ROTATIONAL = tuple(c for c in COORDINATES if c not in ("pelvis_tx", "pelvis_ty", "pelvis_tz"))


@dataclass(frozen=True)
class Segment:
    """A rigid body of the model: carried by a Pinocchio joint, placed in that joint's frame."""

    name: str
    joint: str
    placement: pin.SE3
    inertia: pin.Inertia
    welded_to: str | None = None  # parent segment when rigidly attached (OpenSim WeldJoint)


@dataclass(frozen=True)
class Point:
    """A named point fixed on a segment: the carrying joint and the offset in its frame (m)."""

    name: str
    joint: str
    offset: np.ndarray


@dataclass(eq=False)  # compared by identity: its symbolic functions are cached per instance (dynamics.py)
class CrutchModel:
    """Built model: Pinocchio model, coordinate order, segments, named points and the devices."""

    subject: Subject
    device: Device
    pin: pin.Model
    segments: list[Segment]
    points: dict[str, Point]
    foot_unit_groups: dict[str, str]
    dimensions: dict[str, float]
    coordinates: tuple[str, ...] = COORDINATES
    wrench_bodies: tuple[str, ...] = WRENCH_BODIES
    _data: pin.Data | None = field(default=None, repr=False)

    # ----- coordinate bookkeeping -------------------------------------------------------
    @property
    def nq(self) -> int:
        """Number of generalized coordinates (31)."""
        return len(self.coordinates)

    @cached_property
    def pin_index(self) -> np.ndarray:
        """``pin_index[k]`` is the Pinocchio q index of ``coordinates[k]``."""
        return np.array([self.pin.joints[self.pin.getJointId(c)].idx_q for c in self.coordinates])

    def to_pin(self, x: np.ndarray) -> np.ndarray:
        """Reorder a vector (or rows of a matrix) from coordinate order to Pinocchio order."""
        x = np.asarray(x, dtype=float)
        out = np.empty_like(x)
        out[..., self.pin_index] = x
        return out

    def from_pin(self, x: np.ndarray) -> np.ndarray:
        """Reorder a vector from Pinocchio order to coordinate order."""
        return np.asarray(x, dtype=float)[..., self.pin_index]

    def coordinate_index(self, name: str) -> int:
        """Position of a coordinate in ``coordinates``."""
        return self.coordinates.index(name)

    @property
    def data(self) -> pin.Data:
        """A Pinocchio data object reused by the numeric helpers."""
        if self._data is None:
            self._data = self.pin.createData()
        return self._data

    @property
    def total_mass_kg(self) -> float:
        """Subject plus devices, kg."""
        return float(sum(inertia.mass for inertia in self.pin.inertias))

    @property
    def body_weight_n(self) -> float:
        """Total weight (subject plus devices), N."""
        return self.total_mass_kg * float(-GRAVITY[1])

    # ----- named points -----------------------------------------------------------------
    def foot_unit_names(self, side: str) -> list[str]:
        """Names of the foot-ground contact units under one foot ("r" or "l")."""
        return [n for n in self.points if n.startswith(f"foot_{side}_unit_")]

    def foot_unit_group(self, name: str) -> str:
        """Parameter group of a foot contact unit (heel, midfoot, metatarsal, toes)."""
        return self.foot_unit_groups[name]

    @staticmethod
    def crutch_tip_name(side: str) -> str:
        """Point at the centre of the crutch-tip sphere."""
        return f"crutch_tip_{side}"

    @staticmethod
    def toe_name(side: str) -> str:
        """Metatarsophalangeal joint centre (OpenSim toes-body origin), used for foot clearance."""
        return f"toe_{side}"

    @staticmethod
    def foot_mid_name(side: str) -> str:
        """Midpoint of the foot sole, used for stride length and no-sliding constraints."""
        return f"foot_mid_{side}"

    def point_position(self, name: str, q: np.ndarray) -> np.ndarray:
        """World position of a named point for one configuration (coordinate order), m."""
        return self.points_positions([name], np.asarray(q, dtype=float)[None, :])[0, 0]

    def points_positions(self, names: Sequence[str], q_rows: np.ndarray) -> np.ndarray:
        """World positions (N, len(names), 3) of named points for N configurations, m."""
        q_rows = np.atleast_2d(np.asarray(q_rows, dtype=float))
        if q_rows.shape[1] != self.nq:
            raise ValueError(f"q must have {self.nq} columns (model.coordinates), got {q_rows.shape[1]}")
        out = np.empty((q_rows.shape[0], len(names), 3))
        pts = [self.points[n] for n in names]
        ids = [self.pin.getJointId(p.joint) for p in pts]
        for k, q in enumerate(q_rows):
            pin.forwardKinematics(self.pin, self.data, self.to_pin(q))
            for j, (p, jid) in enumerate(zip(pts, ids)):
                out[k, j] = self.data.oMi[jid].act(p.offset)
        return out

    def point_velocity(self, name: str, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """World velocity of a named point, m/s."""
        p = self.points[name]
        jid = self.pin.getJointId(p.joint)
        pin.forwardKinematics(self.pin, self.data, self.to_pin(q), self.to_pin(qd))
        v_local = self.data.v[jid]
        return self.data.oMi[jid].rotation @ (v_local.linear + np.cross(v_local.angular, p.offset))

    def point_state(self, data: pin.Data, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World position (m) and velocity (m/s) of a named point, read from ``data`` after
        ``pinocchio.forwardKinematics`` with velocities: one kinematics pass serves every point."""
        p = self.points[name]
        jid = self.pin.getJointId(p.joint)
        frame = data.oMi[jid]
        v_local = data.v[jid]
        return frame.act(p.offset), frame.rotation @ (v_local.linear + np.cross(v_local.angular, p.offset))

    def summary(self) -> str:
        """Human-readable description: segments with masses, coordinates, named points."""
        lines = [f"kafo-tuner model: {self.subject.sex}, {self.subject.mass_kg:g} kg, "
                 f"{self.subject.height_m:g} m; total mass with devices {self.total_mass_kg:.2f} kg",
                 f"{'segment':<22}{'mass kg':>9}  carried by joint"]
        for s in self.segments:
            lines.append(f"{s.name:<22}{s.inertia.mass:>9.3f}  {s.joint}"
                         + (f" (welded to {s.welded_to})" if s.welded_to else ""))
        lines.append(f"coordinates ({self.nq}): " + ", ".join(self.coordinates))
        lines.append(f"named points: {len(self.points)} (foot units, toes, foot midpoints, crutch tips)")
        return "\n".join(lines)


# ----- construction -----------------------------------------------------------------------

def point_wrench(force, point):
    """World wrench ``[f; p x f]`` (moment about the origin) of a force applied at a point.

    Works with NumPy arrays and CasADi expressions alike.
    """
    try:
        import casadi as ca

        if isinstance(force, (ca.SX, ca.MX, ca.DM)) or isinstance(point, (ca.SX, ca.MX, ca.DM)):
            return ca.vertcat(force, ca.cross(point, force))
    except ImportError:  # pragma: no cover
        pass
    force = np.asarray(force, dtype=float).reshape(3)
    return np.concatenate([force, np.cross(np.asarray(point, dtype=float).reshape(3), force)])


def _axis_joint(axis: str) -> pin.JointModel:
    """A 1-DOF Pinocchio joint: 'RX', '-RX', ..., 'PX', ...; negative axes are unaligned revolutes."""
    aligned = {"RX": pin.JointModelRX, "RY": pin.JointModelRY, "RZ": pin.JointModelRZ,
               "PX": pin.JointModelPX, "PY": pin.JointModelPY, "PZ": pin.JointModelPZ}
    if axis in aligned:
        return aligned[axis]()
    unit = {"-RX": (-1.0, 0.0, 0.0), "-RY": (0.0, -1.0, 0.0), "-RZ": (0.0, 0.0, -1.0)}[axis]
    return pin.JointModelRevoluteUnaligned(np.array(unit))


def _box_inertia(mass: float, com: Iterable[float], moments: Iterable[float]) -> pin.Inertia:
    """Inertia from mass, CoM (in the carrying frame) and principal moments about the CoM."""
    return pin.Inertia(float(mass), np.asarray(com, dtype=float), np.diag(np.asarray(moments, dtype=float)))


def _segment_inertia(seg: SegmentParameters, com: np.ndarray, long_axis: str = "y") -> pin.Inertia:
    return _box_inertia(seg.mass_kg, com, seg.principal_moments(long_axis))


class _Builder:
    """Adds joints, segments and points to a ``pin.Model`` while recording them."""

    def __init__(self) -> None:
        self.model = pin.Model()
        self.model.name = "kafo_tuner"
        self.model.gravity = pin.Motion(GRAVITY, np.zeros(3))
        self.segments: list[Segment] = []
        self.points: dict[str, Point] = {}

    def chain(self, parent: str | None, offset: Iterable[float], joints: Sequence[tuple[str, str]]) -> str:
        """Append 1-DOF joints (name, axis); the first is placed at ``offset`` in the parent joint frame."""
        parent_id = 0 if parent is None else self.model.getJointId(parent)
        placement = pin.SE3(np.eye(3), np.asarray(offset, dtype=float))
        for name, axis in joints:
            parent_id = self.model.addJoint(parent_id, _axis_joint(axis), placement, name)
            placement = pin.SE3.Identity()
        return self.model.names[parent_id]

    def segment(self, name: str, joint: str, inertia: pin.Inertia,
                placement: pin.SE3 | None = None, welded_to: str | None = None) -> None:
        """Attach a rigid segment to a joint (merged into that joint's inertia)."""
        placement = placement or pin.SE3.Identity()
        jid = self.model.getJointId(joint)
        self.model.appendBodyToJoint(jid, inertia, placement)
        self.model.addFrame(pin.Frame(name, jid, placement, pin.FrameType.BODY))
        self.segments.append(Segment(name, joint, placement, inertia, welded_to))

    def point(self, name: str, joint: str, offset: Iterable[float]) -> None:
        """Register a named point fixed in a joint's frame (also a Pinocchio operational frame)."""
        offset = np.asarray(offset, dtype=float)
        jid = self.model.getJointId(joint)
        self.model.addFrame(pin.Frame(name, jid, pin.SE3(np.eye(3), offset), pin.FrameType.OP_FRAME))
        self.points[name] = Point(name, joint, offset)


def build_model(subject: Subject, device: Device | None = None) -> CrutchModel:
    """Build the 31-DOF crutch-orthosis model scaled to ``subject`` (de Leva 1996 segments)."""
    device = device or Device()
    seg = segment_parameters(subject)
    geom = joint_geometry(subject)
    b = _Builder()
    lt, mt, ut, head = seg["lower_trunk"], seg["middle_trunk"], seg["upper_trunk"], seg["head"]
    thigh, shank, foot = seg["thigh"], seg["shank"], seg["foot"]

    # Pelvis (de Leva lower trunk OMPH-MIDH); origin at the mid-hip point.
    b.chain(None, (0, 0, 0), [("pelvis_tx", "PX"), ("pelvis_ty", "PY"), ("pelvis_tz", "PZ"),
                              ("pelvis_tilt", "RZ"), ("pelvis_list", "RX"), ("pelvis_rotation", "RY")])
    b.segment("pelvis", "pelvis_rotation",
              _segment_inertia(lt, np.array([0.0, (1 - lt.com_fraction) * lt.length_m, 0.0])))

    foot_len = foot.length_m
    ankle_h = geom["ankle_height"]
    sole_y = -(shank.length_m + ankle_h)
    heel_x = -geom["ankle_from_heel_fraction_of_foot"] * foot_len
    layout = load_json("contact/foot_layout.json")["units"]
    foot_unit_groups: dict[str, str] = {}

    for side in SIDES:
        sign = 1.0 if side == "r" else -1.0
        neg = "" if side == "r" else "-"
        hip = b.chain("pelvis_rotation", (0, 0, sign * geom["hip_half_width"]),
                      [(f"hip_flexion_{side}", "RZ"), (f"hip_adduction_{side}", f"{neg}RX"),
                       (f"hip_rotation_{side}", f"{neg}RY")])
        b.segment(f"thigh_{side}", hip, _segment_inertia(thigh, np.array([0.0, -thigh.com_fraction * thigh.length_m, 0.0])))
        b.segment(f"orthosis_thigh_{side}", hip,
                  _link_inertia(device.orthosis_thigh_mass_kg, thigh.length_m,
                                device.orthosis_thigh_com_fraction, device.orthosis_radius_of_gyration_fraction),
                  welded_to=f"thigh_{side}")
        knee = b.chain(hip, (0, -thigh.length_m, 0), [(f"knee_angle_{side}", "-RZ")])
        b.segment(f"shank_{side}", knee, _segment_inertia(shank, np.array([0.0, -shank.com_fraction * shank.length_m, 0.0])))
        foot_com = np.array([heel_x + foot.com_fraction * foot_len, sole_y + 0.4 * ankle_h, 0.0])
        b.segment(f"foot_{side}", knee, _segment_inertia(foot, foot_com, long_axis="x"), welded_to=f"shank_{side}")
        b.segment(f"orthosis_shank_foot_{side}", knee,
                  _link_inertia(device.orthosis_shank_foot_mass_kg, shank.length_m,
                                device.orthosis_shank_foot_com_fraction, device.orthosis_radius_of_gyration_fraction),
                  welded_to=f"shank_{side}")
        for k, unit in enumerate(layout):
            name = f"foot_{side}_unit_{k}"
            b.point(name, knee, (heel_x + unit["x_fraction"] * foot_len, sole_y, sign * unit["z_fraction"] * foot_len))
            foot_unit_groups[name] = unit["group"]
        b.point(f"toe_{side}", knee, (heel_x + geom["mtp_from_heel_fraction_of_foot"] * foot_len,
                                      sole_y + geom["mtp_height"], 0.0))
        b.point(f"foot_mid_{side}", knee, (heel_x + 0.5 * foot_len, sole_y, 0.0))
        b.point(f"heel_{side}", knee, (heel_x, sole_y, 0.0))

    # Torso = middle trunk + upper trunk + head and neck, one rigid body above the lumbar joint.
    lumbar = b.chain("pelvis_rotation", (0, lt.length_m, 0),
                     [("lumbar_extension", "RZ"), ("lumbar_bending", "RX"), ("lumbar_rotation", "RY")])
    c7_y = mt.length_m + ut.length_m
    torso = (_segment_inertia(mt, np.array([0.0, (1 - mt.com_fraction) * mt.length_m, 0.0]))
             + _segment_inertia(ut, np.array([0.0, mt.length_m + (1 - ut.com_fraction) * ut.length_m, 0.0]))
             + _segment_inertia(head, np.array([0.0, c7_y + (1 - head.com_fraction) * head.length_m, 0.0])))
    b.segment("torso", lumbar, torso)

    ua, fa, hand = seg["upper_arm"], seg["forearm"], seg["hand"]
    crutch_len = device.crutch_length_for(subject)
    for side in SIDES:
        sign = 1.0 if side == "r" else -1.0
        neg = "" if side == "r" else "-"
        sh = b.chain(lumbar, (0, c7_y - geom["shoulder_drop_below_c7"], sign * geom["shoulder_half_width"]),
                     [(f"arm_flex_{side}", "RZ"), (f"arm_add_{side}", f"{neg}RX"), (f"arm_rot_{side}", f"{neg}RY")])
        b.segment(f"upper_arm_{side}", sh, _segment_inertia(ua, np.array([0.0, -ua.com_fraction * ua.length_m, 0.0])))
        el = b.chain(sh, (0, -ua.length_m, 0), [(f"elbow_flex_{side}", "RZ"), (f"pro_sup_{side}", f"{neg}RY")])
        b.segment(f"forearm_{side}", el, _segment_inertia(fa, np.array([0.0, -fa.com_fraction * fa.length_m, 0.0])))
        wr = b.chain(el, (0, -fa.length_m, 0), [(f"wrist_flex_{side}", f"{neg}RX"), (f"wrist_dev_{side}", "RZ")])
        b.segment(f"hand_{side}", wr, _segment_inertia(hand, np.array([0.0, -hand.com_fraction * hand.length_m, 0.0])))
        grip_y = -0.5 * hand.length_m
        crutch = _crutch_inertia(device.crutch_mass_kg, crutch_len)
        b.segment(f"crutch_{side}", wr, crutch, placement=pin.SE3(np.eye(3), np.array([0.0, grip_y, 0.0])),
                  welded_to=f"hand_{side}")
        b.point(f"crutch_tip_{side}", wr, (0.0, grip_y - crutch_len + device.crutch_tip_radius_m, 0.0))
        b.point(f"grip_{side}", wr, (0.0, grip_y, 0.0))

    dims = {"thigh_length_m": thigh.length_m, "shank_length_m": shank.length_m, "foot_length_m": foot_len,
            "ankle_height_m": ankle_h, "hip_half_width_m": geom["hip_half_width"],
            "leg_length_m": thigh.length_m + shank.length_m + ankle_h, "crutch_length_m": crutch_len,
            "upper_arm_length_m": ua.length_m, "forearm_length_m": fa.length_m, "hand_length_m": hand.length_m,
            "shoulder_height_above_hip_m": lt.length_m + c7_y - geom["shoulder_drop_below_c7"],
            "shoulder_half_width_m": geom["shoulder_half_width"], "heel_x_m": heel_x}
    return CrutchModel(subject=subject, device=device, pin=b.model, segments=b.segments, points=b.points,
                       foot_unit_groups=foot_unit_groups, dimensions=dims)


def _link_inertia(mass: float, length: float, com_fraction: float, gyration_fraction: float) -> pin.Inertia:
    """A slender orthosis link hanging along -y from its joint: CoM at ``com_fraction`` of ``length``."""
    transverse = mass * (gyration_fraction * length) ** 2
    return _box_inertia(mass, (0.0, -com_fraction * length, 0.0), (transverse, 0.05 * transverse, transverse))


def _crutch_inertia(mass: float, length: float) -> pin.Inertia:
    """A forearm crutch as a slender tube (radius 12.5 mm) from the grip down to the tip, in its grip frame."""
    transverse = mass * length**2 / 12.0
    axial = mass * 0.0125**2
    return _box_inertia(mass, (0.0, -0.5 * length, 0.0), (transverse, axial, transverse))

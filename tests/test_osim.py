"""The OpenSim export (DESIGN.md section 1): the .osim file reproduces the Pinocchio model.

OpenSim 4.6 is the external oracle. Its Python package bundles its own libcasadi and cannot be
imported next to ``casadi``, so ``tests/opensim_oracle.py`` loads the exported file in a
subprocess; data go both ways through ``.npz`` files.

Tolerances: the export writes every number with ``repr`` (17 significant digits) and both
programs evaluate the same kinematic chain in double precision, so agreement is at rounding
level (observed about 1e-13 N m on generalized forces up to ~1e3 N m, and 1e-16 m on
positions). The asserted bounds, 1e-9 relative plus 1e-9 absolute (N, N m) for inverse
dynamics and 1e-9 m for positions, leave four orders of margin for platform differences.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from kafo_tuner import Device, Subject, build_model
from kafo_tuner.model.dynamics import inverse_dynamics
from kafo_tuner.model.crutch_model import Segment
from kafo_tuner.model.osim import _xyz_body_fixed, osim_structure, write_osim

ORACLE = Path(__file__).with_name("opensim_oracle.py")
HAVE_OPENSIM = importlib.util.find_spec("opensim") is not None  # finds it without importing it
needs_opensim = pytest.mark.skipif(
    not HAVE_OPENSIM, reason="the opensim package is not installed (pip install opensim==4.6); "
                             "the OpenSim oracle cannot run")

CASES = {
    "male_72kg_1.72m": (Subject(mass_kg=72, height_m=1.72, sex="male"), None),
    "female_54kg_1.62m": (Subject(mass_kg=54, height_m=1.62, sex="female"), None),
    # Massless welded parts and a set crutch length: the export must still load and agree.
    "female_54kg_1.62m_light_device": (Subject(mass_kg=54, height_m=1.62, sex="female"),
                                       Device(orthosis_thigh_mass_kg=0.0, crutch_length_m=0.9)),
}


def _rotated_model():
    """The default model with rotated placements, to exercise the general export paths.

    Rotates the right hip's joint placement (the CustomJoint's parent offset frame), the torso's
    segment placement (a primary body whose inertia is re-expressed in its joint frame) and the
    right crutch's placement (a WeldJoint offset). Pinocchio's merged joint inertias are updated
    to match, so the model stays self-consistent.
    """
    model = build_model(Subject(mass_kg=72, height_m=1.72, sex="male"))
    pm = model.pin
    hip = pm.getJointId("hip_flexion_r")
    pm.jointPlacements[hip] = pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.2, 0.5), pm.jointPlacements[hip].translation)
    rotated = {"torso": pin.SE3(pin.rpy.rpyToMatrix(-0.4, 0.25, 0.1), np.array([0.01, 0.02, -0.03])),
               "crutch_r": pin.SE3(pin.rpy.rpyToMatrix(0.2, 0.6, -0.35), np.array([0.0, -0.04, 0.02]))}
    segments = []
    for seg in model.segments:
        if seg.name in rotated:
            seg = Segment(seg.name, seg.joint, rotated[seg.name], seg.inertia, seg.welded_to)
        segments.append(seg)
    for joint in {s.joint for s in segments if s.name in rotated}:
        jid = pm.getJointId(joint)
        total = pin.Inertia.Zero()
        for seg in segments:
            if seg.joint == joint:
                total += seg.placement.act(seg.inertia)
        pm.inertias[jid] = total
    model.segments = segments
    return model


CASES["male_rotated_placements"] = (None, None)
N_RANDOM = 10
ID_RTOL = 1e-9
ID_ATOL = 1e-9      # N, N m
POS_ATOL = 1e-9     # m
ROT_ATOL = 1e-12    # rotation-matrix entries


def _states(model, seed: int) -> dict[str, np.ndarray]:
    """Random states (coordinate order) plus two fixed ones: all zero, and static at a random pose."""
    rng = np.random.default_rng(seed)
    n = model.nq
    translational = np.array([c in ("pelvis_tx", "pelvis_ty", "pelvis_tz") for c in model.coordinates])
    q = rng.uniform(-0.5, 0.5, (N_RANDOM, n))          # rad; pelvis translations in m
    qd = rng.uniform(-2.0, 2.0, (N_RANDOM, n))
    qdd = rng.uniform(-10.0, 10.0, (N_RANDOM, n))
    assert translational.sum() == 3
    q = np.vstack([np.zeros(n), q[0], q])
    qd = np.vstack([np.zeros(n), np.zeros(n), qd])
    qdd = np.vstack([np.zeros(n), np.zeros(n), qdd])
    return {"q": q, "qd": qd, "qdd": qdd}


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Build every case, export it, run the OpenSim oracle once for all of them."""
    tmp = tmp_path_factory.mktemp("osim")
    cases = {}
    jobs = []
    for k, (name, (subject, device)) in enumerate(CASES.items()):
        model = build_model(subject, device) if subject is not None else _rotated_model()
        osim_path, states_path, out_path = tmp / f"{name}.osim", tmp / f"{name}_states.npz", tmp / f"{name}_out.npz"
        write_osim(model, str(osim_path))
        states = _states(model, seed=100 + k)
        np.savez(states_path, coordinates=np.array(model.coordinates), **states)
        cases[name] = {"model": model, "states": states, "osim": osim_path, "out": out_path}
        jobs += ["--job", str(osim_path), str(states_path), str(out_path)]
    return cases, jobs


@pytest.fixture(scope="module")
def oracle(exported):
    """Per case: the model, the states and OpenSim's results."""
    cases, jobs = exported
    proc = subprocess.run([sys.executable, str(ORACLE), *jobs], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"OpenSim oracle failed:\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    reports = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert len(reports) == len(cases), proc.stdout
    for case in cases.values():
        with np.load(case["out"], allow_pickle=False) as data:
            case["result"] = {k: data[k] for k in data.files}
    return cases


# ----- the file itself (no OpenSim needed) -------------------------------------------------------

def test_structure_mapping():
    model = build_model(*CASES["male_72kg_1.72m"])
    bodies = {b.name: b for b in osim_structure(model)}
    chains = {name: len(b.chain) for name, b in bodies.items() if not b.welded}
    assert chains == {"pelvis": 6, "thigh_r": 3, "shank_r": 1, "thigh_l": 3, "shank_l": 1, "torso": 3,
                      "upper_arm_r": 3, "forearm_r": 2, "hand_r": 2, "upper_arm_l": 3, "forearm_l": 2, "hand_l": 2}
    welded = {name: b.parent for name, b in bodies.items() if b.welded}
    assert welded == {s.name: s.welded_to for s in model.segments if s.welded_to is not None}
    assert [c.name for c in bodies["pelvis"].chain] == ["pelvis_tx", "pelvis_ty", "pelvis_tz",
                                                        "pelvis_tilt", "pelvis_list", "pelvis_rotation"]


def test_xml_content(tmp_path):
    model = build_model(*CASES["female_54kg_1.62m"])
    path = tmp_path / "model.osim"
    write_osim(model, str(path))
    root = ET.parse(path).getroot()
    assert root.tag == "OpenSimDocument" and root.get("Version") == "40000"
    mdl = root.find("Model")
    assert mdl.findtext("gravity") == "0 -9.81 0"
    coords = [c.get("name") for c in mdl.iter("Coordinate")]
    assert coords == list(model.coordinates)
    assert all(c.findtext("default_value") == "0" for c in mdl.iter("Coordinate"))
    assert len(mdl.findall("JointSet/objects/CustomJoint")) == sum(s.welded_to is None for s in model.segments)
    assert len(mdl.findall("JointSet/objects/WeldJoint")) == sum(s.welded_to is not None for s in model.segments)
    masses = [float(b.findtext("mass")) for b in mdl.findall("BodySet/objects/Body")]
    assert sum(masses) == pytest.approx(model.total_mass_kg, rel=1e-14)
    assert [m.get("name") for m in mdl.findall("MarkerSet/objects/Marker")] == list(model.points)
    for axis in mdl.iter("TransformAxis"):  # every axis is a unit vector with a function
        assert np.linalg.norm([float(x) for x in axis.findtext("axis").split()]) == pytest.approx(1.0)
        assert (axis.find("LinearFunction") is None) == (axis.findtext("coordinates") == "")


def test_xyz_body_fixed_angles_rebuild_rotation():
    rng = np.random.default_rng(3)
    for _ in range(20):
        R = pin.exp3(rng.normal(size=3))
        a, b, c = _xyz_body_fixed(R)
        Rx, Ry, Rz = pin.exp3(np.array([a, 0, 0])), pin.exp3(np.array([0, b, 0])), pin.exp3(np.array([0, 0, c]))
        np.testing.assert_allclose(Rx @ Ry @ Rz, R, atol=1e-12)


# ----- against OpenSim ------------------------------------------------------------------------------

@needs_opensim
@pytest.mark.parametrize("case", list(CASES))
def test_opensim_loads_same_coordinates_and_mass(oracle, case):
    c = oracle[case]
    res, model = c["result"], c["model"]
    assert str(res["log"]) == "", f"OpenSim complained while loading the model:\n{res['log']}"
    assert [str(n) for n in res["model_coordinates"]] == list(model.coordinates)
    assert float(res["total_mass"]) == pytest.approx(model.total_mass_kg, rel=1e-13)
    assert sorted(str(n) for n in res["body_names"]) == sorted(s.name for s in model.segments)
    assert [str(n) for n in res["marker_names"]] == list(model.points)


@needs_opensim
@pytest.mark.parametrize("case", list(CASES))
def test_opensim_inverse_dynamics_equals_model(oracle, case):
    c = oracle[case]
    model, states, tau_osim = c["model"], c["states"], c["result"]["tau"]
    data = model.pin.createData()
    for k, (q, qd, qdd) in enumerate(zip(states["q"], states["qd"], states["qdd"])):
        tau = inverse_dynamics(model, q, qd, qdd)
        tau_pin = model.from_pin(pin.rnea(model.pin, data, model.to_pin(q), model.to_pin(qd), model.to_pin(qdd)))
        for label, ref in (("CrutchModel.inverse_dynamics", tau), ("pinocchio.rnea", tau_pin)):
            err = np.abs(tau_osim[k] - ref)
            worst = int(np.argmax(err - ID_RTOL * np.abs(ref)))
            assert np.all(err <= ID_ATOL + ID_RTOL * np.abs(ref)), (
                f"state {k}: OpenSim vs {label} differ at {model.coordinates[worst]}: "
                f"{tau_osim[k, worst]!r} vs {ref[worst]!r}")


@needs_opensim
@pytest.mark.parametrize("case", list(CASES))
def test_opensim_body_poses_and_com_equal_pinocchio(oracle, case):
    c = oracle[case]
    model, states, res = c["model"], c["states"], c["result"]
    segments = {s.name: s for s in model.segments}
    data = model.pin.createData()
    for k, q in enumerate(states["q"]):
        qp = model.to_pin(q)
        pin.forwardKinematics(model.pin, data, qp)
        for b, name in enumerate(str(n) for n in res["body_names"]):
            seg = segments[name]
            joint_pose = data.oMi[model.pin.getJointId(seg.joint)]
            # Primary bodies use the joint frame; welded ones their placement in it.
            frame = joint_pose * seg.placement if seg.welded_to is not None else joint_pose
            np.testing.assert_allclose(res["body_origin"][k, b], frame.translation, rtol=0, atol=POS_ATOL,
                                       err_msg=f"origin of {name}, state {k}")
            np.testing.assert_allclose(res["body_rotation"][k, b], frame.rotation, rtol=0, atol=ROT_ATOL,
                                       err_msg=f"orientation of {name}, state {k}")
            com = joint_pose.act(seg.placement.act(np.asarray(seg.inertia.lever)))
            np.testing.assert_allclose(res["body_com"][k, b], com, rtol=0, atol=POS_ATOL,
                                       err_msg=f"mass centre of {name}, state {k}")
        np.testing.assert_allclose(res["com"][k], pin.centerOfMass(model.pin, data, qp), rtol=0, atol=POS_ATOL,
                                   err_msg=f"whole-model mass centre, state {k}")


@needs_opensim
@pytest.mark.parametrize("case", list(CASES))
def test_opensim_markers_equal_named_points(oracle, case):
    c = oracle[case]
    model, states, res = c["model"], c["states"], c["result"]
    expected = model.points_positions(list(model.points), states["q"])
    np.testing.assert_allclose(res["marker_position"], expected, rtol=0, atol=POS_ATOL)

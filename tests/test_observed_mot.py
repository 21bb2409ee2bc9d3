"""``ObservedGait.from_mot`` on a ``.mot`` that OpenSim 4.6 itself wrote by running its inverse kinematics.

The exported SCI model (``write_osim``) is driven through one smooth locked-knee gait cycle (31 rows,
a synthetic cycle: any periodic cycle within the joint ranges with the pelvis advancing serves, and
it keeps the test free of the several-minute reference solve). ``tests/opensim_ik.py``, in its own
process (OpenSim bundles its own libcasadi), records the model's markers along it, writes them as a
``.trc``, runs ``InverseKinematicsTool`` on them and leaves the tool's ``ik.mot`` (degrees). The test
reads that file with ``from_mot`` and holds the coordinates, stride, cadence and hip ROM to the input.

The model's markers are on the shanks (feet) and hands (crutches) only, so the 17 upper-body
coordinates are held at their model values (0) in the input and by IK coordinate tasks; the 14
lower-body coordinates are then determined by the markers (the script checks the Jacobian's rank).

Tolerance: to first order a marker misfit of norm ``e`` moves the coordinates by at most
``e / sigma_min`` (the smallest singular value of the marker Jacobian in the free coordinates, least
over the cycle, which the script reports). ``e`` is bounded by sqrt(markers) x the IK's own reported
largest marker error (its errors file prints 1e-8 m steps, so plus half a step); the ``.mot`` prints
8 decimals (of degrees), well below that. On OpenSim 4.6 (IK accuracy 1e-8, reported marker error
at most 2e-8 m, sigma_min 0.10) the bound is 1.3e-6 rad; measured: 1.1e-7 rad on the free
coordinates (knee_angle_l the worst), 1.7e-9 rad on the held ones. The same bound covers the held
coordinates: a radian off there costs the IK objective as much as a metre of marker misfit (both
weight 1).

The bad-file tests write small storage files by hand: each must give a ValueError that says what is
wrong.
"""

from __future__ import annotations

import numpy as np
import pytest

from ik_trial import ROWS, STRIDE_M, opensim_ik
from kafo_tuner.model.crutch_model import COORDINATES
from kafo_tuner.gait.observed import ObservedGait

@pytest.fixture(scope="module")
def ik_run(sci_model, tmp_path_factory):
    """The exported model and cycle, and OpenSim's inverse kinematics of them (``ik.mot``)."""
    return opensim_ik(sci_model, tmp_path_factory.mktemp("opensim_ik"))


def _tolerance(report: dict) -> float:
    """First-order bound on the coordinates' error (rad or m) from the IK's reported marker error."""
    e = np.sqrt(report["markers"]) * (report["marker_error_max_m"] + 0.5e-8)
    return e / report["jacobian_smallest_singular_value"]


def test_opensim_ik_is_well_posed(ik_run):
    r = ik_run["report"]
    assert r["opensim_version"].startswith("4.6"), r["opensim_version"]
    assert r["rows"] == ROWS
    assert r["free"] == len(COORDINATES) - len(ik_run["hold"]) == 14
    assert r["jacobian_rank"] == r["free"]
    assert r["marker_error_max_m"] <= 1e-6, r  # the input is exactly reachable: IK fits it to its accuracy
    assert _tolerance(r) < 1e-5, r


def test_from_mot_reads_opensim_ik(ik_run):
    path = ik_run["dir"] / "ik.mot"
    raw = path.read_text()
    assert raw.startswith("Coordinates") and "inDegrees=yes" in raw  # OpenSim's own file, in degrees
    names, time, q = ik_run["names"], ik_run["time"], ik_run["q"]
    tol = _tolerance(ik_run["report"])

    gait = ObservedGait.from_mot(path)
    rec = gait.recording
    assert rec is not None and rec.source == "ik.mot"
    assert set(rec.coordinates) == set(names)
    np.testing.assert_allclose(rec.time, time, rtol=0, atol=1e-8)  # printed with 8 decimals
    err = {n: float(np.max(np.abs(np.asarray(rec.coordinates[n]) - q[:, j]))) for j, n in enumerate(names)}
    worst = max(err, key=err.get)
    assert err[worst] <= tol, f"{worst} differs by {err[worst]:.3g} (tolerance {tol:.3g}); all: {err}"
    # the columns in the model's order, at the trial's own times
    np.testing.assert_allclose(rec.as_array(np.asarray(rec.time) - rec.time[0]), q, rtol=0, atol=tol)

    tx = names.index("pelvis_tx")
    assert gait.stride_length_m == pytest.approx(q[-1, tx] - q[0, tx], abs=2 * tol)
    assert gait.stride_length_m == pytest.approx(STRIDE_M, abs=2 * tol)
    assert gait.cadence_steps_per_min == pytest.approx(120.0 / (time[-1] - time[0]), rel=1e-7)
    for side, got in (("r", gait.hip_flexion_rom_deg.right), ("l", gait.hip_flexion_rom_deg.left)):
        expected = np.degrees(np.ptp(q[:, names.index(f"hip_flexion_{side}")]))
        assert got == pytest.approx(expected, abs=np.degrees(2 * tol)), side
    assert gait.cycle_s(default=1.0) == pytest.approx(time[-1] - time[0], rel=1e-7)


# ----- files that are not a recorded cycle -------------------------------------------------------

def _mot(labels: list[str], rows: np.ndarray, in_degrees: bool = True) -> str:
    """A storage file as OpenSim writes it (header, labels, tab-separated rows)."""
    head = ["Coordinates", "version=1", f"nRows={len(rows)}", f"nColumns={len(labels)}",
            f"inDegrees={'yes' if in_degrees else 'no'}", "", "endheader", "\t".join(labels)]
    return "\n".join(head + ["\t".join(f"{v:14.8f}" for v in row) for row in rows]) + "\n"


def _good(n: int = 20) -> tuple[list[str], np.ndarray]:
    """A small valid cycle in degrees: time, pelvis_tx and the two hips."""
    t = np.linspace(0.0, 4.0, n)
    w = 2 * np.pi * t / 4.0
    rows = np.column_stack([t, 0.5 * t / 4.0, 15 + 25 * np.sin(w), 15 - 25 * np.sin(w)])
    return ["time", "pelvis_tx", "hip_flexion_r", "hip_flexion_l"], rows


def test_small_handwritten_file_is_read(tmp_path):
    labels, rows = _good()
    path = tmp_path / "good.mot"
    path.write_text(_mot(labels, rows))
    gait = ObservedGait.from_mot(path)
    assert gait.stride_length_m == pytest.approx(0.5)
    assert gait.cadence_steps_per_min == pytest.approx(30.0)
    assert gait.hip_flexion_rom_deg.right == pytest.approx(np.ptp(rows[:, 2]))
    np.testing.assert_allclose(gait.recording.coordinates["hip_flexion_l"], np.radians(rows[:, 3]), atol=1e-9)
    path.write_text(_mot(labels, np.column_stack([rows[:, :2], np.radians(rows[:, 2:])]), in_degrees=False))
    assert ObservedGait.from_mot(path).hip_flexion_rom_deg.left == pytest.approx(np.ptp(rows[:, 3]), abs=1e-5)


def _bad_files() -> dict[str, tuple[str | bytes, str]]:
    labels, rows = _good()
    drifted = rows.copy()
    drifted[:, 2] += np.linspace(0.0, 30.0, len(rows))  # the right hip ends 30 deg from its start
    standing = rows.copy()
    standing[:, 1] = 0.2
    backwards = rows.copy()
    backwards[5], backwards[6] = rows[6], rows[5]
    gap = rows.copy()
    gap[7, 1] = np.nan  # a pelvis_tx gap mid-cycle: every later check would pass it
    fast = rows.copy()
    fast[:, 0] /= 4.0  # a 1 s cycle: 120 steps/min is no crutch gait
    return {
        "no time column": (_mot(["frame", *labels[1:]], rows), r"first column must be 'time'"),
        "time not first": (_mot([labels[1], labels[0], *labels[2:]], rows[:, [1, 0, 2, 3]]),
                           r"first column must be 'time'"),
        "unknown coordinate": (_mot([*labels[:2], "knee_flexion_r", labels[3]], rows),
                               r"unknown coordinates \['knee_flexion_r'\]"),
        "missing hip": (_mot(labels[:3], rows[:, :3]), r"needs the coordinates \['hip_flexion_l'\]"),
        "too few rows": (_mot(labels, rows[:5]), r"5 rows; one gait cycle needs at least 10"),
        "no rows": (_mot(labels, rows[:0]), r"0 rows; one gait cycle needs at least 10"),
        "not one cycle": (_mot(labels, drifted), r"not one gait cycle: hip_flexion_r ends 30\.0 deg"),
        "pelvis not advancing": (_mot(labels, standing), r"pelvis advances 0\.000 m"),
        "time going back": (_mot(labels, backwards), r"time must increase"),
        "nan value": (_mot(labels, gap), r"pelvis_tx at row 8 is nan, not a finite number"),
        "out of range": (_mot(labels, fast), r"not a locked-knee crutch cycle: cadence 120\.0 steps/min.*"
                                             r"\(cadence_steps_per_min: Input should be less than or equal to 90\)"),
        "tiny hip ROM": (_mot(labels, np.column_stack([rows[:, :2], 15 + 0.1 * (rows[:, 2:] - 15)])),
                         r"hip flexion ROM 5\.0/5\.0 deg.*hip flexion ROM must be between 5 and 90"),
        "ragged rows": (_mot(labels, rows).replace("\t" + f"{rows[3, 3]:14.8f}" + "\n", "\n", 1),
                        r"not an OpenSim storage file|one value per column"),
        "no endheader": ("time\tpelvis_tx\n0\t0\n1\t0.5\n", r"not an OpenSim storage file.*: no 'endheader' line$"),
        "text": ("These are my notes on the patient's walk.\nShe walked well.\n", r"no 'endheader' line$"),
        "empty": ("", r"not an OpenSim storage file.*: no 'endheader' line$"),
        "binary": (b"PK\x03\x04\x14\x00\x00\x00\x08\x00\xff\xfe\x80\x81endheader\n\x00\x01",
                   r"not an OpenSim storage file.*can't decode"),
        "words for numbers": (_mot(labels, rows).replace(f"{rows[4, 2]:14.8f}", "   n/a", 1),
                              r"not an OpenSim storage file.*could not convert string to float"),
    }


@pytest.mark.parametrize("case", list(_bad_files()))
def test_bad_file_is_refused_clearly(tmp_path, case):
    content, message = _bad_files()[case]
    path = tmp_path / "trial.mot"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    with pytest.raises(ValueError, match=message) as err:
        ObservedGait.from_mot(path)
    assert str(err.value).startswith("trial.mot: "), str(err.value)  # names the file


def test_missing_file_is_refused_clearly(tmp_path):
    with pytest.raises(ValueError, match=r"absent\.mot: cannot be read: No such file"):
        ObservedGait.from_mot(tmp_path / "absent.mot")


def test_the_clinics_fields_are_laid_over_the_recording(tmp_path):
    import argparse

    from kafo_tuner.cli.gait import add_gait_args, observed_from_args

    labels, rows = _good()
    path = tmp_path / "good.mot"
    path.write_text(_mot(labels, rows))
    parser = argparse.ArgumentParser()
    add_gait_args(parser)
    gait = observed_from_args(parser.parse_args(["--observed-mot", str(path), "--observed-clearance", "3.6", "1.5",
                                                 "--observed-cadence", "28"]))
    read = ObservedGait.from_mot(path)
    assert gait.recording == read.recording and gait.stride_length_m == read.stride_length_m  # from the file
    assert gait.cadence_steps_per_min == 28 and gait.foot_clearance_m.left == pytest.approx(0.015)  # the clinic's
    with pytest.raises(ValueError, match="disagrees with stride x cadence"):  # checked together, as one walk
        read.overlaid(ObservedGait(walking_speed_m_s=3 * read.stride_length_m * read.cadence_steps_per_min / 120))
    with pytest.raises(ValueError, match="one recorded trial"):
        read.overlaid(read)
    assert read.overlaid(None) is read

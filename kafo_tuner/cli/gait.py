"""Command-line flags for the patient's observed locked-knee walk and the problem's formulation."""

from __future__ import annotations

import argparse

from ..ocp.formulation import DEFAULT_TIMING_TOLERANCE, Formulation
from ..gait.observed import ObservedGait


def add_gait_args(p: argparse.ArgumentParser) -> None:
    """--observed-* (what the clinic measured on the locked-knee walk) and the formulation's flags."""
    g = p.add_argument_group("the patient's own locked-knee walk (shapes the reference; default: the study's "
                             "measured walk for the study's subjects, else a typical SCI crutch gait)")
    g.add_argument("--observed-speed", type=float, default=None, metavar="M_S", help="walking speed, m/s")
    g.add_argument("--observed-cadence", type=float, default=None, metavar="PER_MIN", help="steps per minute")
    g.add_argument("--observed-stride", type=float, default=None, metavar="M", help="stride length, m")
    g.add_argument("--observed-hip-rom", type=float, nargs=2, default=None, metavar=("R", "L"),
                   help="hip flexion ROM right and left, deg")
    g.add_argument("--observed-clearance", type=float, nargs=2, default=None, metavar=("R", "L"),
                   help="foot clearance right and left, cm")
    g.add_argument("--observed-mot", default=None, metavar="FILE",
                   help="a recorded locked-knee cycle: OpenSim inverse-kinematics .mot (the values above, if given, are laid "
                        "over what is measured from it)")
    f = p.add_argument_group("formulation")
    f.add_argument("--cost-mode", choices=("integral", "per_distance", "mean"), default="integral",
                   help="the cost integral as is (the study's, default), per metre, or per second")
    f.add_argument("--timing-tolerance", type=float, default=DEFAULT_TIMING_TOLERANCE, metavar="FRACTION",
                   help=f"cycle duration, stride and speed free within the observed walk's +- this fraction "
                        f"(default {DEFAULT_TIMING_TOLERANCE:g})")


def observed_from_args(args: argparse.Namespace) -> ObservedGait | None:
    """The observed walk from the flags, or None when none is given (ValueError / ValidationError: exit 2)."""
    values = {"walking_speed_m_s": args.observed_speed, "cadence_steps_per_min": args.observed_cadence,
              "stride_length_m": args.observed_stride,
              "hip_flexion_rom_deg": args.observed_hip_rom,
              "foot_clearance_m": None if args.observed_clearance is None else [v / 100 for v in args.observed_clearance]}
    given = {k: v for k, v in values.items() if v is not None}
    clinic = ObservedGait(**given) if given else None
    if args.observed_mot:
        return ObservedGait.from_mot(args.observed_mot).overlaid(clinic)
    return clinic


def formulation_from_args(args: argparse.Namespace) -> Formulation | None:
    """The formulation, or None for the default (so that default results keep their cache keys)."""
    form = Formulation(cost_mode=args.cost_mode, timing_tolerance=args.timing_tolerance)
    return None if form == Formulation() else form

"""Command line: ``kafo-tuner model|predict|sweep|serve``.

Bad input ends with a one-paragraph message and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Callable, Sequence

from pydantic import ValidationError

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1


def _add_subject_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("subject")
    g.add_argument("--mass", type=float, required=True, help="body mass without devices, kg")
    g.add_argument("--height", type=float, required=True, help="standing height, m")
    g.add_argument("--sex", choices=("male", "female"), required=True, help="selects the segment table")
    g.add_argument("--hip-capacity", type=float, default=0.8,
                   help="fraction of hip capacity used in the reference walk (0-1], default 0.8")
    d = p.add_argument_group("device")
    d.add_argument("--motor-limit", type=float, default=None, help="knee motor peak torque, N m (default 34)")
    d.add_argument("--crutch-length", type=float, default=None, help="crutch handle-to-tip length, m")


def add_settings_args(p: argparse.ArgumentParser, meshes: Sequence[str], sweep: bool = False) -> None:
    """How to solve (``SolveSettings``): a --preset, and a flag per field that overrides it."""
    from ..ocp.settings import LINEAR_SOLVERS, PRESETS

    g = p.add_argument_group("how to solve (none given: the clinician preset; else a preset and the fields changed "
                             "from it, or fields alone on the default mesh)")
    g.add_argument("--preset", choices=tuple(PRESETS), default=None,
                   help="preview: coarse mesh, minutes (fails the between-node check); clinician: dense_swing_fine, "
                        "half cycle, tolerance 1e-8, several starts per setting; study: the clinician's from one start "
                        "per setting, as the published study solved it")
    g.add_argument("--mesh", choices=tuple(meshes), default=None,
                   help="collocation mesh (default: default; coarse = quick preview; fine = every interval halved; "
                        "dense_support = four times the intervals per multiple support; dense_support_fine = that "
                        "halved; dense_swing = more intervals in the leg swings and after each strike; "
                        "dense_swing_fine = that halved, the clinician's)")
    g.add_argument("--symmetric", action="store_const", const=True, default=None,
                   help="solve half the cycle; the other half is its mirror image (left and right measures equal)")
    g.add_argument("--tol", type=float, default=None, metavar="TOL",
                   help="IPOPT tolerance (default 1e-4; tighter is reached via 1e-4)")
    g.add_argument("--max-iter", type=int, default=None, metavar="N",
                   help="stop each solve after N IPOPT iterations (default 1500)"
                        + ("; a setting stopped unconverged is solved once more from the locked knee or its next "
                           "neighbour" if sweep else ""))
    g.add_argument("--derivatives", choices=("expanded", "compiled", "auto"), default=None,
                   help="CasADi's derivatives (default), compiled node derivatives (needs gcc) or auto (by size)")
    g.add_argument("--skip-unregularised", action="store_const", const=True, default=None,
                   help="with compiled derivatives: IPOPT regularises the Hessian from the start")
    g.add_argument("--linear-solver", choices=LINEAR_SOLVERS, default=None,
                   help="IPOPT's linear solver (default mumps; an HSL solver needs KAFO_HSLLIB)")
    if sweep:
        g.add_argument("--restarts", action="store_const", const=True, default=None,
                       help="solve every prediction again from other starts, keep the lowest objective and report "
                            "the spread of the measures over the starts (about 3x slower)")
    else:
        g.add_argument("--collocation", choices=("trapezoidal", "hermite_simpson", "constant_rates"), default=None,
                       help="collocation scheme (hermite_simpson: each interval's midpoint too, about 2x the time; "
                            "constant_rates: jerk and torque rate held over each interval, after a trapezoidal stage)")


_SETTINGS_FLAGS = {"preset": "--preset", "mesh": "--mesh", "symmetric": "--symmetric", "tolerance": "--tol",
                   "max_iterations": "--max-iter", "derivatives": "--derivatives",
                   "skip_unregularised": "--skip-unregularised", "linear_solver": "--linear-solver",
                   "restarts": "--restarts", "collocation": "--collocation"}


def settings_from_args(args: argparse.Namespace):
    """``SolveSettings`` from the flags given: the clinician preset when none is given; flags without ``--preset``
    change the library's defaults (ValueError naming the flag: exit 2 before anything is solved)."""
    from ..ocp.settings import SolveSettings
    from ..ocp.solve import linear_solver_options

    given = {"preset": args.preset, "mesh": args.mesh, "symmetric": args.symmetric, "tolerance": args.tol,
             "max_iterations": args.max_iter, "derivatives": args.derivatives,
             "skip_unregularised": args.skip_unregularised, "linear_solver": args.linear_solver,
             "restarts": getattr(args, "restarts", None), "collocation": getattr(args, "collocation", None)}
    given = {k: v for k, v in given.items() if v is not None} or {"preset": "clinician"}  # none given: clinician
    try:
        settings = SolveSettings(**given)
    except ValidationError as err:
        first = err.errors()[0]
        field = str(first["loc"][0]) if first["loc"] else "preset"
        raise ValueError(f"{_SETTINGS_FLAGS.get(field, field)} {first.get('input')!r}: "
                         f"{first['msg'].removeprefix('Value error, ')}") from None
    linear_solver_options(settings.linear_solver)  # an HSL solver without its library: ValueError now, not mid-solve
    return settings


def writable_dir(path: str | os.PathLike[str], flag: str, create: bool = True) -> Path:
    """``path`` as a directory that can be written (created if ``create``); ValueError naming ``flag``."""
    p = Path(path).expanduser()
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {p}: exists and is not a directory")
    ancestor = p
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ValueError(f"{flag} {p}: {ancestor} is a file, not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {p}: {ancestor} is not writable")
    if create:
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"{flag} {p}: cannot be created ({exc.strerror or exc})") from None
    return p


def subject_and_device(args: argparse.Namespace):
    """Validated ``Subject`` and ``Device`` from parsed arguments (raises pydantic's ValidationError)."""
    from ..model.subject import Device, Subject

    subject = Subject(mass_kg=args.mass, height_m=args.height, sex=args.sex, hip_capacity=args.hip_capacity)
    overrides = {}
    if args.motor_limit is not None:
        overrides["knee_motor_peak_torque_nm"] = args.motor_limit
    if args.crutch_length is not None:
        overrides["crutch_length_m"] = args.crutch_length
    return subject, Device(**overrides)


def format_validation_error(err: ValidationError) -> str:
    """One line per bad field: 'field: reason (got value)'."""
    lines = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"]) or "input"
        lines.append(f"  {loc}: {e['msg']} (got {e.get('input')!r})")
    return "invalid input:\n" + "\n".join(lines)


def cmd_model(args: argparse.Namespace) -> int:
    """Build the subject's model, print its summary, optionally write the .osim."""
    from ..model.crutch_model import build_model
    from ..model.osim import write_osim

    subject, device = subject_and_device(args)
    model = build_model(subject, device)
    print(model.summary())
    if args.osim:
        write_osim(model, args.osim)
        print(f"wrote {args.osim}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="kafo-tuner", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("model", help="build the subject-scaled model, print a summary, export .osim")
    _add_subject_args(p)
    p.add_argument("--osim", default=None, help="write the model as an OpenSim .osim file")
    p.set_defaults(func=cmd_model)
    for register in _extra_commands():
        register(sub)
    return parser


def _extra_commands() -> list[Callable]:
    """Sub-commands defined in other modules (prediction, sweep, server), if present."""
    out = []
    for mod_name in ("kafo_tuner.cli.predict", "kafo_tuner.cli.sweep", "kafo_tuner.cli.serve"):
        try:
            mod = __import__(mod_name, fromlist=["register"])
        except ModuleNotFoundError as exc:
            if exc.name != mod_name:
                raise
            continue
        out.append(mod.register)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValidationError as err:
        print(f"kafo-tuner {args.command}: {format_validation_error(err)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (ValueError, FileNotFoundError) as err:
        print(f"kafo-tuner {args.command}: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as err:  # a file that cannot be written or read while working: one line, no traceback
        where = f" ({err.filename})" if err.filename else ""
        print(f"kafo-tuner {args.command}: {err.strerror or err}{where}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"kafo-tuner {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

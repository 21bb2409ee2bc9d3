"""Cost of the symbolic inverse dynamics, for planning the optimal control problem.

Prints SX instruction counts, numeric evaluation time, and the time to evaluate its Jacobian
(with respect to q, qd, qdd and the external wrenches), for the default SCI subject.
Run: python benchmarks/dynamics.py
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from kafo_tuner import Subject, build_model
from kafo_tuner.model.dynamics import symbolic_model
from timing import seconds_per_call


def _time_call(fn, args, repeat: int = 2000) -> float:
    return seconds_per_call(fn, args, repeat)


def main() -> None:
    t0 = time.perf_counter()
    model = build_model(Subject(mass_kg=72, height_m=1.72, sex="male"))
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    f = symbolic_model(model).inverse_dynamics
    t_sym = time.perf_counter() - t0
    x = [ca.SX.sym(n, *s) for n, s in (("q", (31, 1)), ("qd", (31, 1)), ("qdd", (31, 1)), ("W", (6, 4)))]
    tau = f(*x)
    allx = ca.vertcat(*[ca.vec(v) for v in x])
    jac = ca.Function("rnea_jacobian", x, [ca.jacobian(tau, allx)])
    lam = ca.SX.sym("lam", 31)
    hes = ca.Function("rnea_hessian", x + [lam], [ca.hessian(ca.dot(lam, tau), allx)[0]])
    rng = np.random.default_rng(0)
    args = [rng.normal(size=(31,)), rng.normal(size=(31,)), rng.normal(size=(31,)), rng.normal(size=(6, 4))]
    print(f"model build (Pinocchio, numeric)     {t_build * 1e3:8.2f} ms")
    print(f"symbolic RNEA construction           {t_sym * 1e3:8.2f} ms")
    print(f"RNEA SX instructions                 {f.n_instructions():8d}")
    print(f"Jacobian SX instructions             {jac.n_instructions():8d}  ({jac.n_instructions() / f.n_instructions():.1f}x)")
    print(f"Lagrangian-Hessian SX instructions   {hes.n_instructions():8d}  ({hes.n_instructions() / f.n_instructions():.1f}x)")
    print(f"RNEA numeric evaluation (SX VM)      {_time_call(f, args) * 1e6:8.2f} us")
    print(f"Jacobian evaluation                  {_time_call(jac, args, 500) * 1e6:8.2f} us")
    print(f"Hessian evaluation                   {_time_call(hes, args + [rng.normal(size=31)], 200) * 1e6:8.2f} us")
    import pinocchio as pin

    data = model.pin.createData()
    qp, vp, ap = (model.to_pin(a) for a in args[:3])
    print(f"pinocchio.rnea (C++, for reference)  {_time_call(lambda: pin.rnea(model.pin, data, qp, vp, ap), []) * 1e6:8.2f} us")


if __name__ == "__main__":
    main()

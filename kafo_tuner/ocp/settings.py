"""``SolveSettings``: how a prediction or a sweep is solved (mesh, scheme, half or whole cycle, tolerance,
derivatives, linear solver, iteration cap, starts), one object taken by ``predict``, ``sweep``, the API and the
CLI alike, with named presets."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt, field_validator, model_validator

DEFAULT_TOLERANCE = 1e-4  # IPOPT's tol, constr_viol_tol (solve.IPOPT_DEFAULTS)
DEFAULT_MAX_ITERATIONS = 1500
LINEAR_SOLVERS = ("mumps", "spral", "ma27", "ma57", "ma77", "ma86", "ma97")
PresetName = Literal["preview", "clinician", "study"]

# what each preset sets; the fields it leaves out keep SolveSettings' defaults
PRESETS: dict[str, dict[str, Any]] = {
    # minutes for a sweep: the coarse mesh, whole cycle; its motion between nodes fails the check (docs/mesh.md)
    "preview": {"mesh": "coarse"},
    # the mesh where halving moves no measure by more than 2 % (formulation 4; docs/mesh.md), half cycle, tight
    # tolerance, every prediction from several starts: each measure's interval from the optima they reach;
    # compiled node derivatives (CasADi's own where they stop unconverged): the sweep in 628 s against 999-1,173 s,
    # at the same optima and recommendation (2026-12-22, docs/performance.md)
    "clinician": {"mesh": "dense_swing_fine", "symmetric": True, "tolerance": 1e-8, "restarts": True,
                  "derivatives": "compiled"},
    # the same problem from one start per setting, as the published study solved it: faster, and intervals only
    # the +-2 % floor
    "study": {"mesh": "dense_swing_fine", "symmetric": True, "tolerance": 1e-8, "derivatives": "compiled"},
}


class SolveSettings(BaseModel):
    """How to solve. ``SolveSettings(preset="clinician", max_iterations=3000)``: a preset, with the fields given
    overriding it; ``SolveSettings()`` is the default mesh, whole cycle, tolerance 1e-4, one start."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    preset: PresetName | None = Field(None, description=(
        "Start from a named set: 'preview' (coarse mesh, minutes; fails the between-node check), 'clinician' "
        "(dense_swing_fine, half cycle, tolerance 1e-8, several starts per setting) or 'study' (the clinician's "
        "from one start per setting, as the published study solved it). Fields given as well override it."))
    mesh: str = Field("default", description=(
        "Collocation mesh: 'coarse', 'default', 'fine' (default halved), 'dense_support' (four times the "
        "intervals while both feet and both crutches are down), 'dense_support_fine' (that halved), 'dense_swing' "
        "(more intervals in the leg swings and after each strike) or 'dense_swing_fine' (that halved: the clinician's)."))
    collocation: Literal["trapezoidal", "hermite_simpson", "constant_rates"] = Field(
        "trapezoidal", description="Collocation scheme (predictions only; a sweep solves trapezoidal).")
    symmetric: bool = Field(False, description=(
        "Solve the first half cycle only; the second is its mirror image (one knee trajectory for both legs)."))
    via_mesh: str | None = Field(None, description=(
        "Solve on this mesh first and start from its solution (an optimum of a finer mesh brought back)."))
    tolerance: float = Field(DEFAULT_TOLERANCE, gt=0, le=1e-2, description=(
        "IPOPT's tolerance (optimality and constraint violation); tighter than 1e-4 is reached via 1e-4."))
    max_iterations: StrictInt | None = Field(None, ge=1, description=(
        f"IPOPT iterations per solve (default {DEFAULT_MAX_ITERATIONS:,})."))
    restarts: bool = Field(False, description=(
        "Sweeps: solve every prediction again from other starts, keep the lowest objective and give each "
        "measure the interval over the starts (about three times the work)."))
    derivatives: Literal["expanded", "compiled", "auto"] = Field("expanded", description=(
        "CasADi's own derivatives, compiled node derivatives (needs a C compiler; faster on large meshes, another "
        "path; the clinician and study presets' choice) or 'auto' (compiled from 64 collocation points on). A "
        "compiled solve that stops unconverged is solved again with CasADi's own."))
    skip_unregularised: bool = Field(False, description=(
        "With compiled derivatives: let IPOPT regularise the Hessian from the start (fewer factorisations)."))
    linear_solver: Literal[LINEAR_SOLVERS] = Field("mumps", description=(  # type: ignore[valid-type]
        "IPOPT's linear solver: MUMPS, SPRAL (built in) or an HSL solver (needs the site's libhsl, KAFO_HSLLIB)."))
    ipopt_options: dict[str, float | int | str] = Field(default_factory=dict, description=(
        "Further IPOPT options for every solve, by CasADi name ('ipopt.mu_init'); Python only."))

    @model_validator(mode="before")
    @classmethod
    def _apply_preset(cls, data: Any) -> Any:
        """Fields the caller did not give take the preset's values."""
        if isinstance(data, dict) and isinstance(data.get("preset"), str) and data["preset"] in PRESETS:
            data = {**PRESETS[data["preset"]], **data}
        return data  # an unknown preset fails as the field's value

    @field_validator("mesh", "via_mesh")
    @classmethod
    def _known_mesh(cls, value: str | None) -> str | None:
        from .mesh import MESH_SIZES  # numpy only; keeps this module light for the results store

        if value is not None and value not in MESH_SIZES:
            raise ValueError(f"unknown mesh {value!r}; choose one of {', '.join(MESH_SIZES)}")
        return value

    @field_validator("linear_solver", "derivatives", mode="before")
    @classmethod
    def _lower_case(cls, value: Any) -> Any:
        return value.strip().lower() if isinstance(value, str) else value

    @classmethod
    def named(cls, preset: PresetName, **changes: Any) -> "SolveSettings":
        """A preset, with ``changes`` overriding it."""
        return cls(preset=preset, **changes)

    def but(self, **changes: Any) -> "SolveSettings":
        """These settings with ``changes`` (validated): the stages of a staged prediction."""
        return type(self).model_validate({**self.model_dump(exclude={"preset"}), **changes})

    def ipopt(self) -> dict[str, Any]:
        """IPOPT options these settings add to ``solve.IPOPT_DEFAULTS`` (tolerance, cap, the caller's extras)."""
        opts: dict[str, Any] = {}
        if self.tolerance != DEFAULT_TOLERANCE:
            t = self.tolerance
            opts.update({"ipopt.tol": t, "ipopt.constr_viol_tol": t, "ipopt.acceptable_tol": 10 * t,
                         "ipopt.acceptable_constr_viol_tol": 10 * t})
        if self.max_iterations is not None:
            opts["ipopt.max_iter"] = int(self.max_iterations)
        opts.update(self.ipopt_options)
        return opts

    def key_fields(self) -> dict[str, Any]:
        """What of these settings determines a result, for the results store's key: the mesh, and every other
        field only where it differs from the default (so default-solved results keep their keys). Derivatives
        and the free variable change IPOPT's path, not the problem: a converged result answers either way."""
        out: dict[str, Any] = {"mesh": self.mesh}
        if self.symmetric:
            out["symmetric"] = "half_cycle"
        if self.tolerance != DEFAULT_TOLERANCE:
            out["tolerance"] = float(self.tolerance)
        if self.max_iterations is not None:
            out["max_iterations"] = int(self.max_iterations)
        if self.collocation != "trapezoidal":
            out["collocation"] = self.collocation
        if self.linear_solver != "mumps":  # another linear solver takes IPOPT along another path, to its own answer
            out["linear_solver"] = self.linear_solver
        if self.ipopt_options:
            out["ipopt_options"] = {k: self.ipopt_options[k] for k in sorted(self.ipopt_options)}
        return out

    @property
    def is_preview(self) -> bool:
        """Coarser or looser than the clinician path (its mesh or 40/32, half cycle, tolerance 1e-8 or tighter): its
        measures have not passed the mesh study, so it is a preview, not for decisions."""
        return not (self.mesh in ("dense_swing_fine", "dense_support_very_fine") and self.symmetric
                    and self.tolerance <= 1e-8)

    def describe(self) -> str:
        """One line for a log or a page: mesh, cycle, tolerance, starts."""
        parts = [f"{self.mesh} mesh", "half cycle" if self.symmetric else "whole cycle", f"tol {self.tolerance:g}"]
        if self.collocation != "trapezoidal":
            parts.append(self.collocation)
        if self.restarts:
            parts.append("several starts")
        if self.derivatives != "expanded":
            parts.append(f"{self.derivatives} derivatives")
        if self.linear_solver != "mumps":
            parts.append(self.linear_solver)
        return (f"{self.preset}: " if self.preset else "") + ", ".join(parts) + (" (preview)" if self.is_preview else "")

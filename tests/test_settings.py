"""``SolveSettings``: presets, validation, what enters the results store's key, and the IPOPT options it gives.

Truths about the object itself; nothing is solved.
"""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from kafo_tuner.ocp.settings import DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE, PRESETS, SolveSettings

DEFAULT = SolveSettings()


# ----------------------------------------------------------------------------- presets

@pytest.mark.parametrize("name", sorted(PRESETS))
def test_a_preset_sets_the_fields_it_names_and_leaves_the_others_at_their_defaults(name):
    s = SolveSettings(preset=name)
    assert s.preset == name and SolveSettings.named(name) == s
    for field in SolveSettings.model_fields:
        if field == "preset":
            continue
        expected = PRESETS[name].get(field, getattr(DEFAULT, field))
        assert getattr(s, field) == expected, field


def test_fields_given_with_a_preset_override_it():
    s = SolveSettings(preset="clinician", tolerance=1e-6, symmetric=False, max_iterations=3000)
    assert (s.tolerance, s.symmetric, s.max_iterations) == (1e-6, False, 3000)
    assert s.mesh == PRESETS["clinician"]["mesh"]  # what was not given is still the preset's
    assert SolveSettings.named("clinician", restarts=False).restarts is False


def test_the_presets_are_what_they_say():
    assert SolveSettings(preset="preview").mesh == "coarse"
    clinician = SolveSettings(preset="clinician")
    assert (clinician.mesh, clinician.symmetric, clinician.tolerance) == ("dense_swing_fine", True, 1e-8)
    assert clinician.restarts  # several starts per setting by default: intervals from the optima they reach
    study = SolveSettings(preset="study")  # the same problem from one start, as the published study solved it
    assert not study.restarts and study.but(restarts=True).model_dump(exclude={"preset"}) == \
        clinician.model_dump(exclude={"preset"})


# ----------------------------------------------------------------------------- validation

def test_but_returns_a_validated_copy_and_leaves_the_settings_unchanged():
    s = SolveSettings(preset="clinician")
    changed = s.but(max_iterations=25)
    assert changed.max_iterations == 25 and s.max_iterations is None
    assert (changed.mesh, changed.symmetric, changed.tolerance) == (s.mesh, s.symmetric, s.tolerance)
    with pytest.raises(ValidationError, match="unknown mesh 'huge'"):
        s.but(mesh="huge")
    with pytest.raises(ValidationError, match="tolerance"):
        s.but(tolerance=-1.0)
    with pytest.raises(ValidationError, match="frozen"):
        s.mesh = "coarse"


@pytest.mark.parametrize("field, value, reason", [
    ("mesh", "huge", "unknown mesh 'huge'; choose one of coarse, default"),
    ("via_mesh", "huge", "unknown mesh 'huge'"),
    ("preset", "quick", "preview.*clinician.*study"),
    ("linear_solver", "pardiso", "'mumps', 'spral', 'ma27'"),
    ("derivatives", "fast", "'expanded', 'compiled' or 'auto'"),
    ("collocation", "simpson", "'trapezoidal', 'hermite_simpson' or 'constant_rates'"),
    ("tolerance", 0.0, "greater than 0"),
    ("max_iterations", 0, "greater than or equal to 1"),
    ("ipopt", {"ipopt.tol": 1e-8}, "Extra inputs are not permitted"),
])
def test_an_unknown_or_impossible_value_is_refused_naming_field_and_value(field, value, reason):
    with pytest.raises(ValidationError, match=reason) as caught:
        SolveSettings(**{field: value})
    text = str(caught.value)
    assert f"\n{field}\n" in text and repr(value) in text, text


def test_the_linear_solver_is_read_in_any_case():
    assert SolveSettings(linear_solver=" SPRAL ").linear_solver == "spral"


def test_the_settings_survive_json_as_a_sweep_sends_them_to_its_runner():
    s = SolveSettings(preset="study", max_iterations=200, linear_solver="spral", ipopt_options={"ipopt.mu_init": 1e-3})
    assert SolveSettings.model_validate(s.model_dump(mode="json")) == s
    assert SolveSettings.model_validate(s.model_dump(mode="json", exclude={"preset"})).model_dump(
        exclude={"preset"}) == s.model_dump(exclude={"preset"})


# ----------------------------------------------------------------------------- the results store's key

def test_the_default_key_is_the_mesh_alone():
    assert DEFAULT.key_fields() == {"mesh": "default"}
    assert SolveSettings(mesh="coarse").key_fields() == {"mesh": "coarse"}
    # defaults given by name, and a preset that only names the mesh: the same key
    named = SolveSettings(mesh="coarse", symmetric=False, tolerance=DEFAULT_TOLERANCE, linear_solver="MUMPS",
                          collocation="trapezoidal")
    assert named.key_fields() == SolveSettings(preset="preview").key_fields() == {"mesh": "coarse"}


@pytest.mark.parametrize("change, entry", [
    ({"tolerance": 1e-8}, {"tolerance": 1e-8}),
    ({"symmetric": True}, {"symmetric": "half_cycle"}),
    ({"linear_solver": "ma57"}, {"linear_solver": "ma57"}),
    ({"max_iterations": 100}, {"max_iterations": 100}),
    ({"collocation": "hermite_simpson"}, {"collocation": "hermite_simpson"}),
    ({"ipopt_options": {"ipopt.mu_init": 1e-3}}, {"ipopt_options": {"ipopt.mu_init": 1e-3}}),
])
def test_a_field_that_changes_the_answer_changes_the_key(change, entry):
    assert DEFAULT.but(**change).key_fields() == {"mesh": "default", **entry}


@pytest.mark.parametrize("change", [{"derivatives": "compiled"}, {"derivatives": "auto"},
                                    {"skip_unregularised": True}, {"restarts": True}])
def test_a_field_that_changes_only_ipopts_path_leaves_the_key(change):
    # (restarts enter the results store's key as request_key's own argument)
    assert DEFAULT.but(**change).key_fields() == DEFAULT.key_fields()


# ----------------------------------------------------------------------------- IPOPT's options

def test_the_defaults_add_no_ipopt_option_to_the_solvers_own_defaults():
    from kafo_tuner.ocp.solve import IPOPT_DEFAULTS

    assert DEFAULT.ipopt() == {}
    assert IPOPT_DEFAULTS["ipopt.tol"] == IPOPT_DEFAULTS["ipopt.constr_viol_tol"] == DEFAULT_TOLERANCE
    assert IPOPT_DEFAULTS["ipopt.max_iter"] == DEFAULT_MAX_ITERATIONS


def test_tolerance_and_iteration_cap_map_to_ipopts_option_names():
    opts = SolveSettings(tolerance=1e-8, max_iterations=25).ipopt()
    assert set(opts) == {"ipopt.tol", "ipopt.constr_viol_tol", "ipopt.acceptable_tol",
                         "ipopt.acceptable_constr_viol_tol", "ipopt.max_iter"}
    assert opts["ipopt.tol"] == opts["ipopt.constr_viol_tol"] == 1e-8
    # the early 'acceptable' exit ten times looser, as IPOPT_DEFAULTS' 1e-3 is for 1e-4
    assert opts["ipopt.acceptable_tol"] == opts["ipopt.acceptable_constr_viol_tol"] == pytest.approx(1e-7)
    assert opts["ipopt.max_iter"] == 25 and isinstance(opts["ipopt.max_iter"], int)
    assert SolveSettings(max_iterations=25).ipopt() == {"ipopt.max_iter": 25}


def test_further_ipopt_options_are_passed_on_and_win():
    opts = SolveSettings(max_iterations=25, ipopt_options={"ipopt.mu_init": 1e-3, "ipopt.max_iter": 7}).ipopt()
    assert opts == {"ipopt.max_iter": 7, "ipopt.mu_init": 1e-3}


# ----------------------------------------------------------------------------- preview or clinician path

@pytest.mark.parametrize("settings, preview", [
    (SolveSettings(preset="clinician"), False), (SolveSettings(preset="study"), False),
    (SolveSettings(preset="clinician", mesh="dense_support_very_fine"), False),  # finer still: not a preview
    (SolveSettings(preset="preview"), True), (SolveSettings(), True),
    (SolveSettings(preset="clinician", tolerance=1e-6), True),      # looser than the mesh study's tolerance
    (SolveSettings(preset="clinician", symmetric=False), True),     # the whole cycle was not in the mesh study
    (SolveSettings(preset="clinician", mesh="dense_support"), True),  # the coarser of the two study meshes
    (SolveSettings(preset="clinician", mesh="dense_support_fine"), True)])  # formulation 3's: fails between nodes
def test_only_the_clinician_path_or_finer_is_not_a_preview(settings, preview):
    assert settings.is_preview is preview
    assert settings.describe().endswith("(preview)") is preview


def test_a_sweep_solved_as_a_preview_says_so_in_its_result_table_and_dashboard(tmp_path):
    """A sweep stopped before any solve still carries how it was solved (no solver run needed)."""
    from kafo_tuner import Device, Subject, sweep
    from kafo_tuner.study.dashboard import dashboard_html
    from kafo_tuner.study.sweep import csv_rows

    def stopped(settings):
        return sweep(Subject(mass_kg=72, height_m=1.72, sex="male"), Device(), {"k_a": [30]}, settings=settings,
                     store=tmp_path, should_stop=lambda: True)

    preview, clinician = stopped(SolveSettings(preset="preview")), stopped(SolveSettings(preset="clinician"))
    assert preview.preview and not clinician.preview
    assert {r["accuracy"] for r in csv_rows(preview)} == {"preview"}
    assert {r["accuracy"] for r in csv_rows(clinician)} == {"clinician"}
    assert "<b>Preview</b>" in dashboard_html(preview, {}, None)
    assert "<b>Preview</b>" not in dashboard_html(clinician, {}, None)

"""NIST StRD nonlinear regression: certified parameters and residual sums of squares.

Score: LRE = −log10(|b − b_cert| / |b_cert|) of the worst parameter (capped at 11 digits).
Requirement: LRE >= 4 on every problem from Start 2 and on all but at most one from Start 1,
with the solver's own finite-difference Jacobian and with the analytic one.
"""

from __future__ import annotations

import numpy as np
import pytest
from nist_strd import MGH10, MODEL_TEXT, MODELS, load_all, lre

from agvtrack.optim import levenberg_marquardt

PROBLEMS = load_all()
MIN_LRE = 4.0

#: name -> (options, Start-1 failures allowed)
CONFIGS = {
    # the defaults: nielsen damping, marquardt scaling, geodesic acceleration
    "default": ({}, 0),
    "trainlm (matlab rule, identity scaling)": (
        {"damping": "matlab", "scaling": "identity", "geodesic": False},
        0,
    ),
    "nielsen + marquardt": ({"damping": "nielsen", "scaling": "marquardt"}, 1),
    "delayed + marquardt": ({"damping": "delayed", "scaling": "marquardt"}, 1),
}


def test_all_seventeen_problems_parsed():
    names = {p.name for p in PROBLEMS}
    assert names == set(MODELS) and len(names) == 17
    for p in PROBLEMS:
        assert p.start1.shape == p.start2.shape == p.certified.shape == p.certified_sd.shape
        assert p.x.shape == p.y.shape and p.x.size >= p.n_params
        assert np.all(p.certified_sd > 0) and p.certified_rss > 0


@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.name)
def test_model_matches_file_formula(problem):
    # the hand-written model implements exactly the formula printed in the .dat file: the text
    # is the file's, and evaluating that text itself gives the model's values
    assert problem.model_text == MODEL_TEXT[problem.name]
    expression = problem.model_text.removeprefix("y=").removesuffix("+e")
    expression = expression.replace("[", "(").replace("]", ")")
    model = MODELS[problem.name][0]
    for b in (problem.certified, problem.start1, problem.start2):
        names = {f"b{i + 1}": value for i, value in enumerate(b)}
        printed = eval(expression, {"exp": np.exp, "x": problem.x, **names})  # noqa: S307
        # round-off relative to the curve's scale (a start point may put a zero crossing in)
        scale = float(np.abs(printed).max())
        np.testing.assert_allclose(model(b, problem.x), printed, rtol=1e-13, atol=1e-14 * scale)


@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: p.name)
def test_analytic_jacobian_matches_complex_step(problem):
    # complex-step derivatives are exact to round-off and independent of the solver's FD
    b = problem.certified
    h = 1e-30
    model = MODELS[problem.name][0]
    reference = np.column_stack(
        [model(b + 1j * h * e, problem.x).imag / h for e in np.eye(problem.n_params)]
    )
    np.testing.assert_allclose(problem.jacobian(b), reference, rtol=1e-12, atol=0)


@pytest.mark.slow
@pytest.mark.parametrize("analytic", [False, True], ids=["fd-jacobian", "analytic-jacobian"])
@pytest.mark.parametrize("config", list(CONFIGS), ids=list(CONFIGS))
def test_certified_values(config, analytic):
    options, allowed_start1_failures = CONFIGS[config]
    failures = {1: [], 2: []}
    for p in PROBLEMS:
        for start_index, start in ((1, p.start1), (2, p.start2)):
            result = levenberg_marquardt(
                p.residual, start, p.jacobian if analytic else None, max_iter=2000, **options
            )
            score = float(lre(result.x, p.certified).min())
            if score < MIN_LRE:
                failures[start_index].append(f"{p.name}: LRE {score:.1f}")
                continue
            assert result.success, (p.name, start_index, result.message)
            rss = 2.0 * result.cost
            if p.name == "Lanczos1":
                # certified RSS 1.4e-25 is itself round-off of data given to 13 digits
                assert rss <= 1e-24, (p.name, start_index, rss)
            else:
                assert lre(rss, p.certified_rss) >= 8.0, (p.name, start_index, rss)
    assert failures[2] == [], failures[2]
    assert len(failures[1]) <= allowed_start1_failures, failures[1]


def test_mgh10_transcription():
    # the transcribed data reproduce the certified RSS to its 11 digits at the certified values
    rss = float(np.sum(MGH10.residual(MGH10.certified) ** 2))
    assert lre(rss, MGH10.certified_rss) >= 10.0
    assert MGH10.x.shape == MGH10.y.shape == (16,)


@pytest.mark.parametrize("analytic", [False, True], ids=["fd-jacobian", "analytic-jacobian"])
def test_mgh10(analytic):
    jac = MGH10.jacobian if analytic else None
    # defaults from Start 2
    result = levenberg_marquardt(MGH10.residual, MGH10.start2, jac)
    assert result.success and lre(result.x, MGH10.certified).min() >= MIN_LRE
    assert lre(2.0 * result.cost, MGH10.certified_rss) >= 8.0
    # Start 1 (far away: b1 = 2 gives outputs near 1e7) needs D = diag(JᵀJ) at the current
    # point: with the running maximum the fit drifts into b1 → 0 and stalls (docs/optim.md)
    result = levenberg_marquardt(
        MGH10.residual, MGH10.start1, jac, scaling="marquardt-current", max_iter=2000
    )
    assert result.success and lre(result.x, MGH10.certified).min() >= MIN_LRE
    assert lre(2.0 * result.cost, MGH10.certified_rss) >= 8.0

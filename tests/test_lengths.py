"""Step 2 in one module (estimator/lengths.py) and the methods' policies (estimator/methods.py)."""

import numpy as np
import pytest

from anthropose_addon.estimator import api, lengths as LN, skeleton as sk
from anthropose_addon.estimator.formats import parse_observation
from anthropose_addon.estimator.methods import METHODS, POLICIES, policy

# A frontal figure with both arms and legs marked parallel (px, y down).
_OBS = {"landmarks": {"vx": [300, 40], "at": [300, 80], "sp": [300, 120], "wt": [300, 220],
                      "ls": [340, 125], "le": [360, 190], "lw": [370, 250], "rs": [260, 125], "re": [240, 190],
                      "rw": [230, 250], "lh": [320, 260], "lk": [322, 350], "la": [324, 440],
                      "rh": [280, 260], "rk": [278, 350], "ra": [276, 440]},
        "parallel": ["LUA", "LLA", "RUA", "LUL", "LLL"]}


def test_methods_are_the_policies():
    assert METHODS == ("paper", "unconstrained", "taylor") == api.METHODS
    assert policy("taylor") is POLICIES["taylor"] and policy(POLICIES["paper"]) is POLICIES["paper"]
    assert [m for m in METHODS if POLICIES[m].anthropometric] == ["paper"]
    assert [m for m in METHODS if not POLICIES[m].optimise] == ["taylor"]


def test_paper_step2_uses_the_cadre_and_the_bands():
    obs = parse_observation(_OBS)
    est = LN.initial_estimate(obs, "paper")
    assert est.cadre is not None and est.cadre["ratios_used"]
    assert np.isclose(sk.model_stature(est.lengths0), 1.0)
    assert est.log_bounds.shape == (len(sk.LENGTH_TYPES), 2) and np.all(est.log_bounds[:, 0] < est.log_bounds[:, 1])
    assert len(est.ratios) == len(est.covering.names) and est.proportion_weight == 1.0
    # measured types get the length_sigmas bounds, the others UNMEASURED_SIGMAS: wider
    half = np.diff(est.log_bounds, axis=1)[:, 0] / 2 / LN.type_values(LN.population_statistics("ansur2").rel_sd)
    assert np.allclose(half[est.measured], 2.0) and np.allclose(half[~est.measured], LN.UNMEASURED_SIGMAS)
    wider = LN.initial_estimate(obs, "paper", length_sigmas=2.5, ratio_sigmas=1.0, proportion_weight=3.0)
    assert np.all(np.diff(wider.log_bounds, axis=1)[est.measured] > np.diff(est.log_bounds, axis=1)[est.measured])
    assert wider.proportion_weight == 3.0


@pytest.mark.parametrize("method", ["unconstrained", "taylor"])
def test_baselines_start_from_the_mean_without_constraints(method):
    est = LN.initial_estimate(parse_observation(_OBS), method)
    mean = LN.population_statistics("ansur2").population.mean
    assert est.cadre is None and est.ratios == [] and est.proportion_weight == 0.0 and not est.measured.any()
    np.testing.assert_allclose(est.lengths0, mean / sk.model_stature(mean))
    np.testing.assert_allclose(np.diff(est.log_bounds, axis=1), 2 * LN.FREE_LOG_HALF_WIDTH)


def test_build_problem_is_step2():
    obs = parse_observation(_OBS)
    warnings = []
    prob, cover, stats, cadre = api._build_problem(obs, api.check_options(), warnings)
    est = LN.initial_estimate(obs, "paper")
    np.testing.assert_array_equal(prob.lengths0, est.lengths0)
    np.testing.assert_array_equal(prob.log_bounds, est.log_bounds)
    assert prob.ratios == est.ratios and cadre == est.cadre and list(warnings) == list(est.warnings)
    assert cover is est.covering and stats is est.ratio_stats


def test_fewer_than_two_marks_fall_back_to_the_mean():
    obs = parse_observation(dict(_OBS, parallel=["LUA"]))
    est = LN.initial_estimate(obs, "paper")
    assert LN.FALLBACK_WARNING in est.warnings and not est.measured.any() and est.cadre["distance"] is None


def _proportion_sd(W):
    """Per length type, the SD of log(L / stature) the whitening implies."""
    return np.sqrt(np.diag(np.linalg.pinv(W.T @ W)))


def test_a_clicked_toe_widens_only_the_foots_length_prior():
    """The toe tip is a convention (skeleton.SITE_CONVENTION_SD): clicked on either side, the foot's length is
    uncertain by its spread too; unclicked (the 14 LSP sites), the prior is the population's as it was."""
    from anthropose_addon.estimator import anthropometry as an
    plain = LN.proportion_prior(an.load_population("ansur2"))
    none = LN.clicked_proportion_prior("ansur2", frozenset())
    assert all(np.array_equal(a, b) for a, b in zip(plain, none))
    lsp = parse_observation({"landmarks": _OBS["landmarks"]})
    est = LN.initial_estimate(lsp, "paper")
    assert np.array_equal(est.proportion_whiten, plain[1])
    left, right = (LN.clicked_proportion_prior("ansur2", frozenset({s})) for s in ("lf", "rf"))
    assert all(np.array_equal(a, b) for a, b in zip(left, right))      # one length for both feet
    sd0, sd1 = _proportion_sd(plain[1]), _proportion_sd(left[1])
    foot = [name for name, _ in sk.LENGTH_TYPES].index("F")
    # the toe's spread, in log units of the foot's length (0.122 statures), adds in quadrature
    pop = an.load_population("ansur2")
    rel = sk.SITE_CONVENTION_SD["lf"] * pop.stature_mean / pop.mean[sk.segment_index("LF")]
    assert sd1[foot] == pytest.approx(np.hypot(sd0[foot], rel), rel=0.05)
    assert sd1[foot] > 1.5 * sd0[foot]
    others = np.delete(np.arange(len(sd0)), foot)
    assert np.allclose(sd1[others], sd0[others], rtol=0.1)
    with_toe = parse_observation({"landmarks": {**_OBS["landmarks"], "lf": [340, 450]}})
    assert np.array_equal(LN.initial_estimate(with_toe, "paper").proportion_whiten, left[1])

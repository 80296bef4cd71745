"""``estimate()``: Algorithm 2 of the paper from a JSON-shaped observation.

Step 1 (the clicks) comes in the observation; Step 2 is
:func:`.lengths.initial_estimate` (used by ``_build_problem``; what each method does
differently is its :class:`.methods.MethodPolicy`); Step 3 is :mod:`.step3_initial_poses` and Step 4
:mod:`.step4_minimise`, run in order by :func:`.solver.solve` (or :func:`.step4_minimise.warm_solve`
from a previous hypothesis).  Nothing here reads the parameter vector.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from . import lengths as ln
from . import skeleton as sk
from . import solver as so
from . import step4_minimise as s4
from .camera import ScaledOrthographic
from .errors import AnthroposeError, ObservationError
from .fileio import first_non_finite
from .formats import ESTIMATE_FORMAT, MIN_SITES, Observation, parse_observation
from .kinematics import KINEMATICS as KIN
from .limits import fitting_limits
from .methods import METHODS, policy
from .objective import definition_weights

__all__ = ["estimate", "check_options", "METHODS", "MIN_SITES", "REFERENCE_HEIGHT_PX"]

#: A person taller than this many pixels (Taylor's minimum scale, :func:`.step3_initial_poses.initial_scale`)
#: is solved on the photo shrunk to it: the solver's weights and rank terms are in pixels, fitted on the bench's
#: 400 px people, and a large person's clicks are off by a share of their size (where a joint centre is), not by
#: a pixel.  Without it a 4x larger photo of the same clicks (a 1600 px person, a phone photo) gave another
#: answer: bench, 100 cases x 4 groups, LSP top-1 3.08 -> 4.09 % of stature, worse than flat 4 -> 21 %.  A
#: smaller person is not magnified: a click is not more precise than a pixel or so however small the person.
REFERENCE_HEIGHT_PX = 400.0
#: The SD of a click (pixels at the reference resolution) at which the objective's pixel weights were fitted:
#: the real-data bench's 1.5 px.  Clicks of another SD weigh ``FITTED_CLICK_SD_PX / SD`` against the priors (the
#: maximum-a-posteriori weighting): rougher clicks let the pose prior and least depth decide more, instead of depth
#: being invented to fit their noise (docs/solver.md, "how precise the clicks are").
FITTED_CLICK_SD_PX = 1.5
#: The click SD (pixels at the reference resolution) of an observation without ``click_sd_px``: clicks of unknown
#: precision, fitted as twice the fitted SD, with the proportion prior's pull scaled as the clicks' (the lengths
#: follow the clicks as they were fitted to; the pose prior and least depth decide more of the depth).  Measured
#: (docs/solver.md, "how precise the clicks are"): on the real-motion bench at 1.5 px it finds the person more
#: often (worse than flat 4 / 7 / 12 / 6 -> 1 / 2 / 3 / 1 % of cases, top-1 0.03-0.28 points better); synthetic
#: clicks of uniform poses lose, which their ``click_sd_px`` gives back (make eval).
DEFAULT_CLICK_SD_PX = 3.0
#: Clicks said to be more precise than this (pixels at the reference resolution) weigh as this.
MIN_CLICK_SD_PX = 0.5


class _SingleThreadBLAS:
    """Limit BLAS to one thread during a solve.

    The solver works on batches of small matrices (about 60 x 60); a
    multithreaded OpenBLAS spends far more time waking threads than
    computing on them (measured here: a batch of 64 solves took 208 ms with
    the default threads, 1.6 ms with one).  threadpoolctl does this safely
    for whichever BLAS numpy was built with; without it we run as is.
    """

    _controller = None

    def __enter__(self):
        try:
            if _SingleThreadBLAS._controller is None:
                from threadpoolctl import ThreadpoolController
                _SingleThreadBLAS._controller = ThreadpoolController()
            self._ctx = _SingleThreadBLAS._controller.limit(limits=1, user_api="blas")
        except Exception:  # threadpoolctl missing or unable to see the BLAS: run unlimited
            self._ctx = None
        return self

    def __exit__(self, *exc):
        if self._ctx is not None:
            self._ctx.restore_original_limits()
        return False

_DEFAULTS = dict(method="paper", max_hypotheses=8, length_sigmas=2.0, ratio_sigmas=2.0,
                 max_candidates=8, max_iter=40, warm_start=None, warm_iter=30, anchor=None,
                 limit_margin_deg=0.0,
                 proportion_prior=1.0)


#: Allowed range of each numeric option: (integer?, lowest, highest).
_OPTION_RANGES = {"max_hypotheses": (True, 1, 1000), "max_candidates": (True, 1, 1000), "max_iter": (True, 1, 10_000),
                  "warm_iter": (True, 1, 10_000),
                  "length_sigmas": (False, 1e-3, 100.0), "ratio_sigmas": (False, 1e-3, 100.0),
                  "limit_margin_deg": (False, 0.0, 90.0), "proportion_prior": (False, 0.0, 1e3)}


def _check_options(opts):
    unknown = set(opts) - set(_DEFAULTS)
    if unknown:
        raise AnthroposeError(f"unknown estimate option(s) {sorted(unknown)}; known: {sorted(_DEFAULTS)}")
    o = dict(_DEFAULTS, **opts)
    if not isinstance(o["method"], str) or o["method"] not in METHODS:
        raise AnthroposeError(f"unknown method {o['method']!r}; choose one of {', '.join(METHODS)}")
    for k, (integer, lo, hi) in _OPTION_RANGES.items():
        v = o[k]
        kind = "an integer" if integer else "a number"
        # booleans are ints in Python, not numbers to the user
        if isinstance(v, bool) or not isinstance(v, (int, np.integer) if integer else (int, float, np.integer, np.floating)):
            raise AnthroposeError(f"option {k} must be {kind} from {lo} to {hi}, got {type(v).__name__} {v!r}")
        if not (lo <= v <= hi and math.isfinite(v)):  # the range first: math.isfinite overflows on a huge int
            raise AnthroposeError(f"option {k} must be {kind} from {lo} to {hi}, got {v!r}")
        o[k] = int(v) if integer else float(v)
    for name in ("warm_start", "anchor"):
        if o[name] is not None and not isinstance(o[name], dict):
            raise AnthroposeError(f"{name} must be a hypothesis (an object from an estimate's 'hypotheses') or None, "
                                  f"got {type(o[name]).__name__}")
    if o["anchor"] is not None and o["warm_start"] is None:
        raise AnthroposeError("anchor is the pose a warm re-solve stays near: pass warm_start as well")
    return o


def check_options(**options) -> dict:
    """Validate options of :func:`estimate` without estimating (e.g. a harness config, before its trials run).

    Returns the options with the defaults filled in; raises :class:`AnthroposeError` naming a bad one.
    """
    return _check_options(options)


def _check_output(est: dict) -> dict:
    """Every number of the estimate is finite (NaN/infinity are not JSON and mean a failed solve)."""
    where = first_non_finite(est)
    if where is not None:
        raise AnthroposeError(f"the solver produced a non-finite number at {where}: the landmarks are degenerate "
                              "(check for swapped sides, clicks far apart from the others, or a mis-scaled file)")
    return est


def _build_problem(obs: Observation, o, warnings):
    """Step 2 (:func:`.lengths.initial_estimate`) and the joint limits as a :class:`.solver.Problem`.

    Returns ``(problem, covering set, covering-ratio statistics, cadre info)``; Step 2's warnings
    are appended to ``warnings``.
    """
    pol = policy(o["method"])
    s2 = ln.initial_estimate(obs, pol, length_sigmas=o["length_sigmas"], ratio_sigmas=o["ratio_sigmas"],
                             proportion_weight=o["proportion_prior"])
    warnings.extend(s2.warnings)
    lim = fitting_limits()
    margin = math.radians(o["limit_margin_deg"])
    prob = so.Problem(sites=obs.sites, uv=np.array([obs.landmarks[s] for s in obs.sites]), lengths0=s2.lengths0,
                      log_bounds=s2.log_bounds, limits=np.column_stack([lim.lower - margin, lim.upper + margin]),
                      ratios=s2.ratios, forced=dict(obs.depth), parallel=tuple(obs.parallel),
                      proportion_mean=s2.proportion_mean, proportion_whiten=s2.proportion_whiten,
                      proportion_weight=s2.proportion_weight,
                      # the baselines stay the paper's objective: no pose-prior pull
                      pose_prior_fit=s4.POSE_PRIOR_FIT if pol.priors else 0.0,
                      flat_weight=s4.FLAT_WEIGHT if pol.priors else 0.0,
                      parallel_weight=s4.PARALLEL_WEIGHT if pol.priors else 0.0,
                      focal_px=math.inf if obs.focal_px is None else obs.focal_px,
                      principal=None if obs.focal_px is None else 0.5 * np.array(obs.image, float))
    return prob, s2.covering, s2.ratio_stats, s2.cadre


def click_sd_px(obs: Observation, k: float = 1.0) -> float:
    """The SD of one click at the reference resolution: the observation's ``click_sd_px`` (photo pixels) times
    ``k`` (the photo's pixels to the reference resolution's), else :data:`DEFAULT_CLICK_SD_PX`."""
    return DEFAULT_CLICK_SD_PX if obs.click_sd_px is None else float(obs.click_sd_px) * k


def click_weight(obs: Observation, k: float = 1.0) -> float:
    """The weight of the clicks' rows against the priors: :data:`FITTED_CLICK_SD_PX` over the click SD."""
    return FITTED_CLICK_SD_PX / max(click_sd_px(obs, k), MIN_CLICK_SD_PX)


def _check_geometry(obs: Observation, warnings):
    if len(obs.sites) < MIN_SITES:
        raise ObservationError(
            f"too few landmarks: {len(obs.sites)} clicked ({', '.join(obs.sites)}); click at least {MIN_SITES} sites, "
            "e.g. both hips and a shoulder, plus the ends of the limbs you want posed")
    pts = np.array([obs.landmarks[s] for s in obs.sites])
    c = pts - pts.mean(axis=0)
    sv = np.linalg.svd(c, compute_uv=False)
    if sv[0] < 1e-9:
        raise ObservationError("all landmarks are at one pixel: click each site where it is on the photo")
    if sv[1] < 1e-3 * sv[0]:
        warnings.append("all clicked sites lie on one line: the rotation about that line cannot be known; "
                        "click sites off that line (e.g. both shoulders and both hips)")
    # A left/right swap that makes the body impossible is not checked here: the fit's reprojection
    # error tells, and estimate() warns when it is large.


def _hypothesis_dict(h: so.Hypothesis, rank: int, stats, prob, k: float = 1.0) -> dict:
    """One hypothesis as JSON; the pixel quantities back at the photo's resolution (``prob`` is ``k`` times it)."""
    S = float(sk.model_stature(h.lengths))
    L = h.lengths / S
    P = h.sites / S
    out = {
        "rank": rank, "cost": h.cost / k ** 2, "rms_px": h.rms_px / k,
        "sites": {s: [float(v) for v in P[i]] for i, s in enumerate(sk.SITES)},
        "lengths": {s: float(L[i]) for i, s in enumerate(sk.SEGMENT_NAMES)},
        "ratios": {n: ln.ratio_value(L, num, den) for n, num, den in zip(stats.names, stats.numerators, stats.denominators)},
        "angles": {}, "frames": {}, "depth": {},
        "camera": {"scale": h.scale * S / k, "translation": [float(v) / k for v in h.translation],
                   "rotation": h.root.tolist()},
    }
    if math.isfinite(prob.focal_px):
        out["camera"]["focal_px"] = float(prob.focal_px) / k
        out["camera"]["principal"] = [float(v) / k for v in prob.principal]
    res = (prob.camera(h.scale, h.translation).project(h.sites[prob.obs]) - prob.uv) / k
    out["residuals_px"] = {s: [float(v) for v in res[i]] for i, s in enumerate(prob.sites)}
    th = np.degrees(h.angles)
    a = 0   # the joint's first angle
    for j in sk.JOINTS:
        out["angles"][j.id] = [float(v) for v in th[a:a + len(j.dofs)]]
        a += len(j.dofs)
    for i, seg in enumerate(sk.SEGMENTS):
        out["frames"][seg.id] = h.frames[i].tolist()
        d = P[KIN.distal[i]] - P[KIN.proximal[i]]
        n = float(np.linalg.norm(d))
        ang = math.degrees(math.asin(max(-1.0, min(1.0, d[2] / n)))) if n > 0 else 0.0
        out["depth"][seg.id] = "" if abs(ang) < 1.0 else ("toward" if ang > 0 else "away")
    return out


def _solve(prob, obs, o, s0, k=1.0):
    """Steps 3-4, or the warm re-solve from ``o["warm_start"]`` (a hypothesis at the photo's resolution;
    ``prob`` is ``k`` times it)."""
    warm = o["warm_start"]
    prob_lengths0 = prob.lengths0
    if warm is not None:
        try:
            L = np.array([warm["lengths"][s_] for s_ in sk.SEGMENT_NAMES], dtype=float)
        except (KeyError, TypeError, ValueError, OverflowError):
            raise AnthroposeError("warm_start is not a hypothesis of an anthropose.estimate/1: it has no lengths") from None
        if not (np.all(np.isfinite(L)) and np.all(L > 0)):
            raise AnthroposeError("warm_start hypothesis has non-positive or non-finite lengths")
        # Re-solve around the previous body: its lengths become the reference (the bounds, bands and
        # prior are absolute, so nothing else changes).
        prob = dataclasses.replace(prob, lengths0=L)
        x, R = s4.warm_vector(prob, _rescaled_hypothesis(warm, k))
        anchor = None if o["anchor"] is None else s4.warm_vector(prob, _rescaled_hypothesis(o["anchor"], k))
        held = "anchor" if o["anchor"] is not None else "warm_start"      # the pose whose clicks a drag moved
        flips = s4.flip_edges(prob, x, R, tuple(obs.depth))
        h = so.warm_solve(prob, x, R, max_iter=o["warm_iter"], flip_chain_edges=flips, anchor=anchor,
                          moved=_moved_sites(obs, held, o[held]))
        holds = _holds_forced(h, obs)
        if holds and not (flips and so.RESCUE_RMS_PX and h.rms_px > so.RESCUE_RMS_PX):
            return [h]
        # The mirrored limb was out of reach from the previous pose (its forced sign is not held, or the
        # flipped fit misses the clicks: a forearm at 9 px RMS that a search from scratch fits at 1.4): search
        # again from scratch with the forced signs, and keep the better fit (slower, but the flip the artist
        # asked for is found whenever the limits allow it).  The length prior is absolute, so the costs compare.
        prob = dataclasses.replace(prob, lengths0=prob_lengths0)
    pol = policy(o["method"])
    hyps = so.solve(prob, s0, max_hypotheses=o["max_hypotheses"], max_candidates=o["max_candidates"],
                    optimise=pol.optimise, free_lengths=pol.optimise, max_iter=o["max_iter"])
    if warm is not None and holds and not (hyps and hyps[0].cost < h.cost and _holds_forced(hyps[0], obs)):
        return [h]
    return hyps


def _holds_forced(h, obs: Observation) -> bool:
    """Whether hypothesis ``h`` lies as every segment the observation forces (its ``depth``) is forced."""
    return all(h.depth_sign(seg) == sign for seg, sign in obs.depth.items())


#: A click this far (photo pixels) from where a hypothesis had it has moved (a drag).
MOVED_PX = 0.5


def _moved_sites(obs: Observation, name: str, hyp: dict) -> tuple:
    """Sites clicked now but not, or elsewhere, when ``hyp`` was solved: where a hypothesis's camera shows a
    site, less its ``residuals_px``, is where it was clicked.  A hypothesis without residuals (an older
    estimate) moves nothing.  ``name``: the option ``hyp`` came as, for the error."""
    res = hyp.get("residuals_px")
    if res is None:
        return ()
    bad = f"{name} is not a hypothesis of an anthropose.estimate/1: its residuals_px"
    try:
        cam = ScaledOrthographic.from_dict(hyp["camera"])
        names = [s for s in obs.sites if s in res]
        was = cam.project(np.array([hyp["sites"][s] for s in names], float).reshape(-1, 3)) - np.array(
            [res[s] for s in names], float).reshape(-1, 2)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise AnthroposeError(f"{bad} must map sites to [du, dv] pixels ({type(exc).__name__} {exc})") from None
    now = np.array([obs.landmarks[s] for s in names], float).reshape(-1, 2)
    moved = {s for s, d in zip(names, np.linalg.norm(now - was, axis=1)) if not d <= MOVED_PX}
    return tuple(s for s in obs.sites if s in moved or s not in res)


def _rescaled_hypothesis(hyp: dict, k: float) -> dict:
    """A hypothesis dict whose camera scale and translation are ``k`` times (a shallow copy).  Anything
    malformed is passed on as it is, for :func:`.step4_minimise.warm_vector` to name."""
    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool)
    cam = hyp.get("camera") if isinstance(hyp, dict) else None
    if not (isinstance(cam, dict) and number(cam.get("scale")) and isinstance(cam.get("translation"), (list, tuple))
            and all(number(v) for v in cam["translation"])):
        return hyp
    return {**hyp, "camera": {**cam, "scale": cam["scale"] * k, "translation": [v * k for v in cam["translation"]]}}


def _result_warnings(obs: Observation, best: dict) -> list[str]:
    """What the best hypothesis could not do: a forced depth sign it does not hold, clicks it misses by far."""
    out = []
    for seg, sign in obs.depth.items():
        want = "toward" if sign > 0 else "away"
        if best["depth"].get(seg) != want:
            out.append(
                f"{seg} could not be turned {want} the camera while fitting the clicks within the joint limits; "
                f"it lies {'nearly parallel to the image' if not best['depth'].get(seg) else best['depth'][seg]}")
    if best["rms_px"] > max(3.0, 0.02 * best["camera"]["scale"]):
        out.append(f"the best pose misses the clicks by {best['rms_px']:.1f} px RMS: check for swapped left/right "
                   "landmarks or a mis-clicked site")
    return out


def estimate(observation, **options) -> dict:
    """Estimate segment-length ratios and 3D pose from clicked landmarks.

    Parameters
    ----------
    observation : dict
        ``anthropose.observation/1`` (see ``docs/formats.md``): pixel
        landmarks, segments marked parallel to the image plane, population,
        optional forced depth signs.
    method : {"paper", "unconstrained", "taylor"}
        The pipeline, or one of the baselines (see :data:`METHODS`).
    max_hypotheses : int
        How many distinct solutions to return at most (default 8), best first;
        fewer when the others miss the clicks by far
        (:func:`.step4_minimise.fitting`).
    warm_start : dict, optional
        A hypothesis of a previous estimate of (nearly) the same
        observation: skips Step 3 and refines from it (a dragged point, or
        a flip when the observation's ``depth`` forces one segment).
    warm_iter : int
        Iterations of that warm re-solve (default 30; the add-on's live
        drag takes a few per mouse move and the full budget on release).
    anchor : dict, optional
        With ``warm_start``: the hypothesis whose 3D sites a drag's re-solve
        stays near (default the warm start itself).  The add-on passes the
        pose a drag started from, so every move of one drag solves the same
        problem and the release lands where one re-solve would.
    length_sigmas, ratio_sigmas : float
        Widths of the length bounds and covering-ratio bands, in population
        standard deviations around the initial estimate (default 2).

    Returns
    -------
    dict
        ``anthropose.estimate/1``.

    Raises
    ------
    AnthroposeError
        On bad input (the message says what is wrong and how to fix it).
    """
    t_start = time.perf_counter()
    o = _check_options(options)
    obs = parse_observation(observation)
    warnings = list(obs.warnings)
    _check_geometry(obs, warnings)
    # Step 2 as well as the solve with one BLAS thread: the estimate's numbers do not depend on how many threads
    # the caller's BLAS runs (a dask worker runs one, a forked pool the machine's: the cadre's distance differed
    # in its last digits)
    with _SingleThreadBLAS():
        prob, cover, stats, cadre = _build_problem(obs, o, warnings)
        pol = policy(o["method"])
        s0, s_min = so.initial_scale(prob, obs.parallel)
        # a large person's photo shrunk to the reference resolution (and the camera back in _hypothesis_dict)
        k = REFERENCE_HEIGHT_PX / s_min if math.isfinite(s_min) and s_min > REFERENCE_HEIGHT_PX else 1.0
        prob, s0, s_min = prob.rescaled(k), s0 * k, s_min * k
        if pol.minimum_scale:
            s0 = s_min
        if pol.priors:
            prob.robust_px = s4.ROBUST_FRACTION * s0     # s0: the person's height in pixels, roughly
            w = click_weight(obs, k)
            prob.site_weight = w * definition_weights(prob.sites, s4.ROBUST_FRACTION)
            if obs.click_sd_px is None:
                # precision unknown: the proportions keep their fitted balance against the clicks (a declared SD
                # is the clicks' alone: rough clicks then leave the lengths to the prior, as they should)
                prob.proportion_weight *= w
        hyps = _solve(prob, obs, o, s0, k)
        if not hyps or not all(np.all(np.isfinite(h.sites)) for h in hyps):
            raise AnthroposeError("the solver did not converge to a finite pose; check the landmarks for swapped sides")
        out_h = [_hypothesis_dict(h, r, stats, prob, k) for r, h in enumerate(hyps)]
    warnings += _result_warnings(obs, out_h[0])
    return _check_output({
        "format": ESTIMATE_FORMAT,
        "method": o["method"],
        "population": obs.population,
        "covering_set": list(cover.names),
        "cadre_model": cadre,
        "dof_names": {j.id: [d.name for d in j.dofs] for j in sk.JOINTS},
        "warnings": warnings,
        # the click SD the fit assumed, in the photo's pixels: the observation's as given, else the default's
        "click_sd_px": float(obs.click_sd_px) if obs.click_sd_px is not None else DEFAULT_CLICK_SD_PX / k,
        "solve_ms": 1000.0 * (time.perf_counter() - t_start),
        "hypotheses": out_h,
    })

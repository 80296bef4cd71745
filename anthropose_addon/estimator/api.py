"""``estimate()``: Algorithm 2 of the paper from a JSON-shaped observation.

Step 1 (the clicks) comes in the observation; Step 2 is
:func:`.anthropometry.initial_lengths`; Steps 3-4 are :mod:`.solver`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from functools import lru_cache

import numpy as np

from . import anthropometry as an
from . import skeleton as sk
from . import solver as so
from .errors import AnthroposeError, ObservationError
from .fileio import first_non_finite
from .formats import ESTIMATE_FORMAT, Observation, parse_observation, projected_length
from .kinematics import KINEMATICS as KIN
from .limits import joint_limits

__all__ = ["estimate", "check_options", "METHODS", "MIN_SITES"]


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

#: ``paper``: the full pipeline.  ``unconstrained``: the same minimisation
#: from the population mean without the anthropometric constraints (no cadre
#: selection, no ratio bands, lengths free within x0.6..x1.65).  ``taylor``:
#: Taylor 2000: known (population-mean) lengths, the minimum feasible scale,
#: every depth-sign combination, no optimisation.
METHODS = ("paper", "unconstrained", "taylor")

#: Fewer clicked sites than this cannot fix a scale, a rotation and a pose.
MIN_SITES = 3

_DEFAULTS = dict(method="paper", max_hypotheses=8, length_sigmas=2.0, ratio_sigmas=2.0,
                 max_candidates=8, max_iter=40, warm_start=None, limit_margin_deg=0.0,
                 proportion_prior=1.0)


@lru_cache(maxsize=None)
def _statistics(population: str):
    pop = an.load_population(population)
    family = an.cadre_family(pop)
    cover = an.covering_set(family)
    stats = an.ratio_stats(family, cover.names)
    rel_sd = an.length_sigma(pop) / pop.mean
    return pop, family, cover, stats, rel_sd, _proportion_prior(pop)


def _proportion_prior(pop, n_samples=20000, seed=0):
    """Mean and whitening matrix of log(L_type / stature) over the population.

    The proportions are a nonlinear function of the lengths, so their
    statistics are taken from a (seeded) sample of the population's
    Gaussian.  13 proportions of one stature have 12 degrees of freedom;
    the whitening keeps the 12 non-degenerate principal directions, so the
    squared prior distance of a person is chi-square with 12 dof.
    """
    rng = np.random.default_rng(seed)
    # The person's lengths vary (the survey's covariance) and so does where each site is clicked
    # (the definition SD of each segment's two ends, anthropometry.definition_sd): both widen the prior.
    cov = np.asarray(pop.cov, float) + np.diag(an.definition_sd(pop) ** 2)
    L = rng.multivariate_normal(np.asarray(pop.mean, float), cov, n_samples)
    L = L[(L > 0).all(axis=1)]
    first = so.FIRST_OF_TYPE
    rel = np.log(L[:, first]) - np.log(sk.model_stature(L))[:, None]
    mu = rel.mean(axis=0)
    lam, V = np.linalg.eigh(np.cov(rel, rowvar=False))
    keep = lam > 1e-6 * lam.max()
    W = (V[:, keep] / np.sqrt(lam[keep])).T               # (12, 13): W^T W = pinv(cov)
    return mu, W


_TYPE_OF = {seg: t for t, (_, segs) in enumerate(sk.LENGTH_TYPES) for seg in segs}


def _type_values(per_segment):
    """One value per length type (its first segment's)."""
    return np.array([per_segment[sk.segment_index(segs[0])] for _, segs in sk.LENGTH_TYPES])


def _ratio_value(L, num, den):
    idx = {s: i for i, s in enumerate(sk.SEGMENT_NAMES)}
    return float(sum(L[idx[s]] for s in num) / sum(L[idx[s]] for s in den))


#: Allowed range of each numeric option: (integer?, lowest, highest).
_OPTION_RANGES = {"max_hypotheses": (True, 1, 1000), "max_candidates": (True, 1, 1000), "max_iter": (True, 1, 10_000),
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
    if o["warm_start"] is not None and not isinstance(o["warm_start"], dict):
        raise AnthroposeError("warm_start must be a hypothesis (an object from an estimate's 'hypotheses') or None, "
                              f"got {type(o['warm_start']).__name__}")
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
    pop, family, cover, stats, rel_sd, (prior_mu, prior_W) = _statistics(obs.population)
    method = o["method"]
    cadre = None
    observed = np.zeros(len(sk.LENGTH_TYPES), dtype=bool)   # length types Step 2 measured
    if method == "paper":
        projected = {seg: projected_length(obs.landmarks, seg) for seg in obs.parallel}
        init = an.initial_lengths(projected, family)
        warnings.extend(init.warnings)
        cadre = {"index": int(init.model_index), "kind": init.model_kind,
                 "distance": None if not math.isfinite(init.distance) else float(init.distance),
                 "ratios_used": list(init.ratio_names)}
        if not init.fallback:
            for name in init.used:
                for seg in name.split("+"):
                    observed[_TYPE_OF[seg]] = True
        # q* is one of 143 extreme-but-plausible bodies; in the directions the marked segments did
        # not measure, its lengths are arbitrary extremes.  Keep q*'s lengths where Step 2 measured
        # them and the population mean elsewhere.
        seg_obs = observed[so.KIN.type_of_segment]
        L_mm = np.where(seg_obs, np.asarray(init.lengths, dtype=float), np.asarray(pop.mean, dtype=float))
    else:
        L_mm = np.asarray(pop.mean, dtype=float)
    L0 = L_mm / sk.model_stature(L_mm)
    base = np.log(_type_values(L0))
    if method == "paper":
        # the paper's l_j - sigma_j <= l_j <= l_j + sigma_j, widened to length_sigmas; 3 sigma where unmeasured
        half = np.where(observed, o["length_sigmas"], 3.0) * _type_values(rel_sd)
    else:
        half = np.full(len(base), 0.5)
    log_bounds = np.column_stack([base - half, base + half])
    lim = joint_limits()
    margin = math.radians(o["limit_margin_deg"])
    limits = np.column_stack([lim.lower - margin, lim.upper + margin])
    ratios = []
    if method == "paper":
        idx = {s_: i for i, s_ in enumerate(sk.SEGMENT_NAMES)}
        for name, num, den, mu, sd in zip(stats.names, stats.numerators, stats.denominators, stats.mean, stats.sd):
            r0 = _ratio_value(L0, num, den)
            measured = all(observed[_TYPE_OF[x]] for x in num + den)
            band = (o["ratio_sigmas"] if measured else 3.0) * sd / mu
            ratios.append(([idx[x] for x in num], [idx[x] for x in den], math.log(r0) - band, math.log(r0) + band))
    prob = so.Problem(sites=obs.sites, uv=np.array([obs.landmarks[s] for s in obs.sites]), lengths0=L0,
                      log_bounds=log_bounds, limits=limits, ratios=ratios, forced=dict(obs.depth),
                      parallel=tuple(obs.parallel),
                      proportion_mean=prior_mu, proportion_whiten=prior_W,
                      proportion_weight=o["proportion_prior"] if method == "paper" else 0.0,
                      # the baselines stay the paper's objective: no pose-prior pull
                      pose_prior_fit=so.POSE_PRIOR_FIT if method == "paper" else 0.0,
                      flat_weight=so.FLAT_WEIGHT if method == "paper" else 0.0,
                      parallel_weight=so.PARALLEL_WEIGHT if method == "paper" else 0.0)
    return prob, cover, stats, cadre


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


def _hypothesis_dict(h: so.Hypothesis, rank: int, stats) -> dict:
    S = float(sk.model_stature(h.lengths))
    L = h.lengths / S
    P = h.sites / S
    out = {
        "rank": rank, "cost": h.cost, "rms_px": h.rms_px,
        "sites": {s: [float(v) for v in P[i]] for i, s in enumerate(sk.SITES)},
        "lengths": {s: float(L[i]) for i, s in enumerate(sk.SEGMENT_NAMES)},
        "ratios": {n: _ratio_value(L, num, den) for n, num, den in zip(stats.names, stats.numerators, stats.denominators)},
        "angles": {}, "frames": {}, "depth": {},
        "camera": {"scale": h.scale * S, "translation": [float(v) for v in h.translation],
                   "rotation": h.root.tolist()},
    }
    th = np.degrees(h.angles)
    k = 0
    for j in sk.JOINTS:
        out["angles"][j.id] = [float(v) for v in th[k:k + len(j.dofs)]]
        k += len(j.dofs)
    for i, seg in enumerate(sk.SEGMENTS):
        out["frames"][seg.id] = h.frames[i].tolist()
        d = P[KIN.distal[i]] - P[KIN.proximal[i]]
        n = float(np.linalg.norm(d))
        ang = math.degrees(math.asin(max(-1.0, min(1.0, d[2] / n)))) if n > 0 else 0.0
        out["depth"][seg.id] = "" if abs(ang) < 1.0 else ("toward" if ang > 0 else "away")
    return out


def _warm_vector(prob: so.Problem, hyp: dict):
    """Parameter vector and reference rotation of a previous hypothesis (checked: shapes, finiteness, ranges)."""
    bad = "warm_start is not a hypothesis of an anthropose.estimate/1"
    try:
        cam = hyp["camera"]
        R = np.array(cam["rotation"], dtype=float)
        s = cam["scale"]
        t = np.array(cam["translation"], dtype=float)
        ang = [np.asarray(hyp["angles"][j.id], dtype=float) for j in sk.JOINTS]
        L = np.array([hyp["lengths"][s_] for s_ in sk.SEGMENT_NAMES], dtype=float)
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise AnthroposeError(f"{bad}: {type(exc).__name__} {exc} (pass a hypothesis of an earlier estimate)") from None
    for j, a in zip(sk.JOINTS, ang):
        if a.shape != (len(j.dofs),):
            raise AnthroposeError(f"{bad}: angles of {j.id} must be {len(j.dofs)} numbers (degrees)")
    ang = np.radians(np.concatenate(ang))
    if isinstance(s, bool) or not isinstance(s, (int, float)):
        raise AnthroposeError(f"{bad}: camera scale must be a number")
    s = float(s)
    if R.shape != (3, 3) or t.shape != (2,):
        raise AnthroposeError(f"{bad}: camera rotation must be 3x3 and translation 2 numbers")
    if not all(np.all(np.isfinite(v)) for v in (R, t, ang, L)) or not (math.isfinite(s) and 0 < s < 1e12):
        raise AnthroposeError(f"{bad}: its camera, angles or lengths hold non-finite or non-positive numbers")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0:
        raise AnthroposeError(f"{bad}: camera rotation is not a rotation matrix")
    if np.any(np.abs(t) > 1e7) or not np.all(L > 0):
        raise AnthroposeError(f"{bad}: camera translation out of range or lengths not positive")
    x = np.zeros(so.N_PARAMS)
    x[so.I_LOGS] = math.log(s)
    x[so.I_TX], x[so.I_TY] = t
    x[so.I_THETA] = np.clip(ang, prob.limits[:, 0], prob.limits[:, 1])
    x[so.I_U] = np.log(_type_values(L) / _type_values(prob.lengths0))
    return x, R


def _flip_edges(prob: so.Problem, x, R, seg_ids):
    """Depth targets that re-fit the limb of every forced segment the start pose does not honour.

    ``seg_ids``: the forced segments (one id or several; one not in ``prob.forced`` is flipped from how it
    lies).  On each chain holding one of them that lies the wrong way (or within 1 degree of the image), every
    clicked pair keeps its present depth sign but the forced segments, which get their forced sign (one already
    honoured too, so an earlier flip on the same limb stays).  Returns a list of ``(edges, targets, chain)``,
    one per chain to re-fit, or None when the start pose honours them all.
    """
    seg_ids = (seg_ids,) if isinstance(seg_ids, str) else tuple(seg_ids)
    s = math.exp(x[so.I_LOGS])
    edges = so.make_edges(prob, s)
    L, P, *_ = so._pose(prob, x[None], R[None])
    P = P[0]
    targets = np.zeros(len(edges))
    wrong = set()
    for k, e in enumerate(edges):
        cur = P[e.j, 2] - P[e.i, 2]
        targets[k] = math.copysign(e.dz, cur)
        # a forced segment's own pair (make_edges marks it), or any pair of a listed body not forced
        want = e.forced or (-np.sign(cur) or 1.0 if e.body in seg_ids and e.body not in prob.forced else 0)
        if not want:
            continue
        targets[k] = want * e.dz
        if e.body in seg_ids and cur * want <= math.sin(math.radians(1.0)) * np.linalg.norm(P[e.j] - P[e.i]):
            wrong.add(e.chain)
    out = []
    for chain in sorted(wrong):
        keep = [k for k, e in enumerate(edges) if e.chain == chain]
        out.append(([edges[k] for k in keep], targets[keep], chain))
    return out or None


def _depth_sign(h: so.Hypothesis, seg: str, min_deg=1.0) -> int:
    """+1 if the segment's distal end is nearer the camera, -1 if farther, 0 within min_deg of the image."""
    k = sk.segment_index(seg)
    d = h.sites[KIN.distal[k]] - h.sites[KIN.proximal[k]]
    n = float(np.linalg.norm(d))
    if n == 0 or abs(d[2]) < math.sin(math.radians(min_deg)) * n:
        return 0
    return 1 if d[2] > 0 else -1


def _solve(prob, obs, o, s0):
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
        x, R = _warm_vector(prob, warm)
        h = so.warm_solve(prob, x, R, flip_chain_edges=_flip_edges(prob, x, R, tuple(obs.depth)))
        if all(_depth_sign(h, seg) == sign for seg, sign in obs.depth.items()):
            return [h]
        # The mirrored limb was out of reach from the previous pose: search again from scratch with the
        # forced signs (slower, but the flip the artist asked for is found whenever the limits allow it).
        prob = dataclasses.replace(prob, lengths0=prob_lengths0)
    return so.solve(prob, s0, max_hypotheses=o["max_hypotheses"], max_candidates=o["max_candidates"],
                    optimise=o["method"] != "taylor", free_lengths=o["method"] != "taylor",
                    max_iter=o["max_iter"])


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
        How many distinct solutions to return (default 8), best first.
    warm_start : dict, optional
        A hypothesis of a previous estimate of (nearly) the same
        observation: skips Step 3 and refines from it (a dragged point, or
        a flip when the observation's ``depth`` forces one segment).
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
    prob, cover, stats, cadre = _build_problem(obs, o, warnings)
    s0, s_min = so.initial_scale(prob, obs.parallel)
    if o["method"] == "taylor":
        s0 = s_min
    if o["method"] == "paper":
        prob.robust_px = so.ROBUST_FRACTION * s0     # s0: the person's height in pixels, roughly
    with _SingleThreadBLAS():
        hyps = _solve(prob, obs, o, s0)
    if not hyps or not all(np.all(np.isfinite(h.sites)) for h in hyps):
        raise AnthroposeError("the solver did not converge to a finite pose; check the landmarks for swapped sides")
    out_h = [_hypothesis_dict(h, r, stats) for r, h in enumerate(hyps)]
    best = out_h[0]
    for seg, sign in obs.depth.items():
        want = "toward" if sign > 0 else "away"
        if best["depth"].get(seg) != want:
            warnings.append(
                f"{seg} could not be turned {want} the camera while fitting the clicks within the joint limits; "
                f"it lies {'nearly parallel to the image' if not best['depth'].get(seg) else best['depth'][seg]}")
    scale = best["camera"]["scale"]
    if best["rms_px"] > max(3.0, 0.02 * scale):
        warnings.append(
            f"the best pose misses the clicks by {best['rms_px']:.1f} px RMS: check for swapped left/right "
            "landmarks or a mis-clicked site")
    return _check_output({
        "format": ESTIMATE_FORMAT,
        "method": o["method"],
        "population": obs.population,
        "covering_set": list(cover.names),
        "cadre_model": cadre,
        "dof_names": {j.id: [d.name for d in j.dofs] for j in sk.JOINTS},
        "warnings": warnings,
        "solve_ms": 1000.0 * (time.perf_counter() - t_start),
        "hypotheses": out_h,
    })

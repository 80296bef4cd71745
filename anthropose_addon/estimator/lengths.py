"""Step 2 of Algorithm 2 (§4.2): initial lengths, their bounds, the ratio bands and the proportion prior.

One entry, :func:`initial_estimate`: from an observation and a method it returns the initial
segment lengths L0 (stature units), the bounds on each length type's log, the covering-ratio bands,
the population's proportion prior, which cadre model was chosen, and the warnings.  The population
statistics it uses (cadre family, covering set, the Mahalanobis choice of q*) are
:mod:`.anthropometry`'s; what each method takes of it is its :class:`.methods.MethodPolicy`.

>>> est = initial_estimate(parse_observation(obs), "paper")
>>> est.lengths0, est.log_bounds, est.ratios, est.cadre
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Mapping

import numpy as np

from . import anthropometry as an
from . import skeleton as sk
from .errors import ObservationError
from .formats import Observation, projected_length
from .kinematics import KINEMATICS as KIN
from .layout import FIRST_OF_TYPE
from .methods import MethodPolicy, policy

__all__ = ["FALLBACK_WARNING", "InitialLengths", "initial_lengths", "LengthsEstimate", "initial_estimate",
           "PopulationStatistics", "population_statistics", "proportion_prior", "clicked_proportion_prior",
           "type_values", "ratio_value", "UNMEASURED_SIGMAS", "FREE_LOG_HALF_WIDTH"]

FALLBACK_WARNING = "fewer than two parallel segments: initial lengths are the population mean"

#: Width, in population SDs, of the length bounds and ratio bands of what the marked segments did not
#: measure: q*'s lengths there are arbitrary extremes of the cadre, so they get more room.
UNMEASURED_SIGMAS = 3.0
#: Half-width of the log-length bounds without the anthropometric constraints: x0.6..x1.65 of the mean.
FREE_LOG_HALF_WIDTH = 0.5

_TYPE_OF = {seg: t for t, (_, segs) in enumerate(sk.LENGTH_TYPES) for seg in segs}
_SEG_INDEX = {s: i for i, s in enumerate(sk.SEGMENT_NAMES)}


def type_values(per_segment):
    """One value per length type (its first segment's), from a (22,) per-segment vector."""
    return np.asarray(per_segment, dtype=float)[FIRST_OF_TYPE]


def ratio_value(L, num, den) -> float:
    """sum(L[num]) / sum(L[den]) for segment ids ``num``, ``den`` of a (22,) length vector."""
    return float(sum(L[_SEG_INDEX[s]] for s in num) / sum(L[_SEG_INDEX[s]] for s in den))


# ---------------------------------------------------------------------------
# q*: the cadre model the marked segments point to
# ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class InitialLengths:
    """The cadre model q* of §4.2.

    Attributes
    ----------
    model_index : int
        q* (0-based index into ``family.lengths``); the mean model (0) on fallback.
    model_kind : str
        ``"mean"``, ``"axial"`` or ``"corner"``.
    lengths : ndarray, shape (22,)
        Initial segment lengths in mm (the lengths of model q*).
    used : tuple of str
        Table 3 lengths that had a projected length (e.g. ``("UT+LT", "LUA")``).
    ratio_names : tuple of str, length |K|
        Ratios s_k formed from them, ``"num/den"`` as in :class:`.anthropometry.RatioTable`.
    observed : ndarray, shape (|K|,)
        s_k from the projected lengths.
    model_ratios : ndarray, shape (|K|,)
        r_{k,q*}.
    distance : float
        The minimised Mahalanobis form; NaN on fallback.
    warnings : tuple of str
    fallback : bool
        True when fewer than two Table 3 lengths were usable.
    """

    model_index: int
    model_kind: str
    lengths: np.ndarray
    used: tuple[str, ...]
    ratio_names: tuple[str, ...]
    observed: np.ndarray
    model_ratios: np.ndarray
    distance: float
    warnings: tuple[str, ...] = field(default_factory=tuple)
    fallback: bool = False


_VALID_KEYS = sk.SEGMENT_NAMES + ("UT+LT",)
_TABLE3_OF = {s: t for t, segs in enumerate(an.TABLE3) if len(segs) == 1 for s in segs}


def _check_projected(projected) -> dict[str, float]:
    if not isinstance(projected, Mapping):
        raise ObservationError(
            "parallel segments must be a mapping {segment id: projected length in pixels}, "
            f"e.g. {{'LUA': 120.0}}; got {type(projected).__name__}")
    out = {}
    for key, val in projected.items():
        if not isinstance(key, str) or key not in _VALID_KEYS:
            raise ObservationError(
                f"unknown segment {key!r} marked as parallel to the image plane: "
                f"use one of {', '.join(_VALID_KEYS)}")
        try:
            h = float(val)
        except (TypeError, ValueError):
            raise ObservationError(
                f"projected length of {key} is {val!r}, not a number: give its image length in pixels") from None
        if not math.isfinite(h):
            raise ObservationError(
                f"projected length of {key} is {h}: give a finite image length in pixels "
                "(check that both end landmarks were clicked)")
        if h <= 0:
            raise ObservationError(
                f"projected length of {key} is {h:g} px: it must be positive; unmark the segment "
                "or fix its end landmarks (they coincide or are swapped)")
        out[key] = h
    return out


def _table3_lengths(h: dict[str, float], warnings: list[str]) -> dict[int, float]:
    """Table 3 index -> projected length: right sides stand for the left, both sides averaged, UT+LT summed."""
    sums: dict[int, list[float]] = {}
    ignored = []
    for key, val in h.items():
        if key == "UT+LT" or key in ("UT", "LT"):
            continue
        left = sk.mirror_name(key) if key.startswith("R") else key
        if left in _TABLE3_OF:
            sums.setdefault(_TABLE3_OF[left], []).append(val)
        else:
            ignored.append(key)
    if "UT+LT" in h:
        sums[0] = [h["UT+LT"]]
        if "UT" in h or "LT" in h:
            warnings.append("both UT+LT and UT/LT were marked: the UT+LT length is used")
    elif "UT" in h and "LT" in h:
        sums[0] = [h["UT"] + h["LT"]]
    elif "UT" in h or "LT" in h:
        one = "UT" if "UT" in h else "LT"
        warnings.append(f"{one} is marked parallel but {'LT' if one == 'UT' else 'UT'} is not: "
                        "the torso (UT+LT) needs both and is not used")
    if ignored:
        warnings.append(f"segments not used for initial lengths (not in Table 3): {', '.join(sorted(ignored))}")
    for t, vals in sums.items():
        if len(vals) > 1:
            a, b = min(vals), max(vals)
            if b > 1.25 * a:
                warnings.append(f"left and right {sk.segment_part(an.TABLE3[t][0])[0]} ({an.TABLE3_NAMES[t]} and "
                                f"{sk.mirror_name(an.TABLE3_NAMES[t])}) projected lengths differ by "
                                f"{100 * (b / a - 1):.0f}%: their mean is used")
    return {t: float(np.mean(v)) for t, v in sums.items()}


def initial_lengths(projected: Mapping[str, float], family: an.CadreFamily, *,
                    ridge: float = 0.1) -> InitialLengths:
    """Initial anthropometric estimate q* of §4.2 (Step 2 of Algorithm 2).

    Parameters
    ----------
    projected : mapping of str to float
        Segment id -> projected image length h_i (pixels) of the segments the
        user marked as nearly parallel to the image plane.  Ids are those of
        :data:`.skeleton.SEGMENT_NAMES`, plus ``"UT+LT"`` for a whole torso.
        Right segments stand for their left type (Table 3 uses the left
        side); when both sides are marked their mean is used.  ``UT+LT`` is
        usable when it is given directly or when both ``UT`` and ``LT`` are
        marked (h = h_UT + h_LT).  Segments outside Table 3 (HD, NK, eyes,
        hands) are ignored with a warning.
    family : CadreFamily
    ridge : float
        Shrinkage of the ratio covariance, see :func:`.anthropometry.nearest_model`.

    Returns
    -------
    InitialLengths
        q* by :func:`.anthropometry.nearest_model` over the ratios of the usable
        Table 3 lengths; with fewer than two of them the population mean, with
        :data:`FALLBACK_WARNING`.

    Raises
    ------
    ObservationError
        Unknown segment id, non-numeric, NaN/inf, zero or negative length.
    """
    if not isinstance(family, an.CadreFamily):
        raise ObservationError(
            f"initial_lengths needs a CadreFamily (cadre_family(load_population(...))), not {type(family).__name__}")
    warnings: list[str] = []
    hbar = _table3_lengths(_check_projected(projected), warnings)
    used = tuple(an.TABLE3_NAMES[t] for t in sorted(hbar))
    if len(hbar) < 2:
        warnings.append(FALLBACK_WARNING)
        return InitialLengths(model_index=0, model_kind=family.kinds[0],
                              lengths=np.array(family.lengths[0]), used=used, ratio_names=(),
                              observed=np.zeros(0), model_ratios=np.zeros(0), distance=float("nan"),
                              warnings=tuple(warnings), fallback=True)
    near = an.nearest_model(family, hbar, ridge=ridge)
    q = near.index
    return InitialLengths(model_index=q, model_kind=family.kinds[q], lengths=np.array(family.lengths[q]),
                          used=used, ratio_names=near.ratio_names, observed=near.observed,
                          model_ratios=near.model_ratios, distance=near.distance,
                          warnings=tuple(warnings), fallback=False)


# ---------------------------------------------------------------------------
# The population's statistics, once per population
# ---------------------------------------------------------------------------

def proportion_prior(pop: an.Population, n_samples=20000, seed=0, clicked=()):
    """Mean and whitening matrix of log(L_type / stature) over the population.

    The proportions are a nonlinear function of the lengths, so their
    statistics are taken from a (seeded) sample of the population's
    Gaussian.  A convention site among ``clicked`` (:data:`.skeleton.SITE_CONVENTION_SD`, either side)
    widens its segment's length by its spread.  13 proportions of one stature have 12 degrees of freedom;
    the whitening keeps the 12 non-degenerate principal directions, so the
    squared prior distance of a person is chi-square with 12 dof.

    Returns
    -------
    mean : ndarray, shape (13,)
    whiten : ndarray, shape (12, 13)
        ``W^T W = pinv(cov)``.
    """
    rng = np.random.default_rng(seed)
    # The person's lengths vary (the survey's covariance) and so does where each site is clicked
    # (the definition SD of each segment's two ends, anthropometry.definition_sd): both widen the prior.
    var = an.definition_sd(pop) ** 2
    # a toe tip clicked where one convention or another puts it: the foot's length is that uncertain too
    conv = {s for c in clicked for s in (c, sk.mirror_name(c)) if s in sk.SITE_CONVENTION_SD}
    for i, seg in enumerate(sk.SEGMENTS):
        for site in {seg.proximal, seg.distal} & conv:
            var[i] += (sk.SITE_CONVENTION_SD[site] * pop.stature_mean) ** 2
    cov = np.asarray(pop.cov, float) + np.diag(var)
    L = rng.multivariate_normal(np.asarray(pop.mean, float), cov, n_samples)
    L = L[(L > 0).all(axis=1)]
    rel = np.log(L[:, FIRST_OF_TYPE]) - np.log(sk.model_stature(L))[:, None]
    mu = rel.mean(axis=0)
    lam, V = np.linalg.eigh(np.cov(rel, rowvar=False))
    keep = lam > 1e-6 * lam.max()
    W = (V[:, keep] / np.sqrt(lam[keep])).T
    return mu, W


@dataclass(frozen=True, eq=False)
class PopulationStatistics:
    """What Step 2 needs of one population (computed once; the proportion prior depends on which convention
    sites are clicked too: :func:`clicked_proportion_prior`)."""

    population: an.Population
    family: an.CadreFamily
    covering: an.CoveringSet
    ratio_stats: an.RatioStats
    #: Per-segment length SD relative to the mean, (22,).
    rel_sd: np.ndarray


@lru_cache(maxsize=16)
def clicked_proportion_prior(population: str, conventions: frozenset = frozenset()) -> tuple[np.ndarray, np.ndarray]:
    """:func:`proportion_prior` of a population with the convention sites clicked (cached; the prior's sample
    takes ~50 ms)."""
    return proportion_prior(an.load_population(population), clicked=conventions)


@lru_cache(maxsize=None)
def population_statistics(population: str) -> PopulationStatistics:
    """The cadre family, covering set, ratio statistics and proportion prior of a population (cached)."""
    pop = an.load_population(population)
    family = an.cadre_family(pop)
    cover = an.covering_set(family)
    return PopulationStatistics(population=pop, family=family, covering=cover,
                                ratio_stats=an.ratio_stats(family, cover.names),
                                rel_sd=an.length_sigma(pop) / pop.mean)


# ---------------------------------------------------------------------------
# Step 2
# ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class LengthsEstimate:
    """The result of Step 2: everything the minimisation needs to know about the lengths.

    Attributes
    ----------
    lengths0 : ndarray, shape (22,)
        Initial segment lengths, stature units (the model's stature is 1).
    log_bounds : ndarray, shape (13, 2)
        Bounds on the log of each length type (:data:`.skeleton.LENGTH_TYPES`), stature units.
    ratios : list of (list of int, list of int, float, float)
        Covering-set bands: numerator and denominator segment indices, and the bounds of the
        log ratio (empty without the anthropometric constraints).
    proportion_mean, proportion_whiten : ndarray
        The population's proportion prior, the clicked convention sites' spread included
        (:func:`clicked_proportion_prior`).
    proportion_weight : float
        Its weight (pixels per SD; 0 when the method has no priors).
    measured : ndarray of bool, shape (13,)
        The length types the marked segments measured.
    cadre : dict or None
        The chosen cadre model for the estimate's ``cadre_model`` (None without the constraints).
    covering : CoveringSet
    ratio_stats : RatioStats
        Statistics of the covering ratios over the cadre (the estimate reports these ratios).
    warnings : tuple of str
    """

    lengths0: np.ndarray
    log_bounds: np.ndarray
    ratios: list
    proportion_mean: np.ndarray
    proportion_whiten: np.ndarray
    proportion_weight: float
    measured: np.ndarray
    cadre: dict | None
    covering: an.CoveringSet
    ratio_stats: an.RatioStats
    warnings: tuple[str, ...] = ()


def _cadre_lengths(obs: Observation, st: PopulationStatistics, warnings: list):
    """q*'s lengths (mm) where the marked segments measured them, the mean elsewhere; the cadre info."""
    init = initial_lengths({seg: projected_length(obs.landmarks, seg) for seg in obs.parallel}, st.family)
    warnings.extend(init.warnings)
    cadre = {"index": int(init.model_index), "kind": init.model_kind,
             "distance": None if not math.isfinite(init.distance) else float(init.distance),
             "ratios_used": list(init.ratio_names)}
    measured = np.zeros(len(sk.LENGTH_TYPES), dtype=bool)
    if not init.fallback:
        for name in init.used:
            for seg in name.split("+"):
                measured[_TYPE_OF[seg]] = True
    # q* is one of 143 extreme-but-plausible bodies; in the directions the marked segments did
    # not measure, its lengths are arbitrary extremes.  Keep q*'s lengths where Step 2 measured
    # them and the population mean elsewhere.
    L_mm = np.where(measured[KIN.type_of_segment], np.asarray(init.lengths, dtype=float),
                    np.asarray(st.population.mean, dtype=float))
    return L_mm, measured, cadre


def _ratio_bands(L0, measured, stats: an.RatioStats, ratio_sigmas: float) -> list:
    """The covering ratios' bands on log(num / den) around L0's ratios (§4.3), wider where unmeasured."""
    bands = []
    for num, den, mu, sd in zip(stats.numerators, stats.denominators, stats.mean, stats.sd):
        r0 = ratio_value(L0, num, den)
        band = (ratio_sigmas if all(measured[_TYPE_OF[x]] for x in num + den) else UNMEASURED_SIGMAS) * sd / mu
        bands.append(([_SEG_INDEX[x] for x in num], [_SEG_INDEX[x] for x in den],
                      math.log(r0) - band, math.log(r0) + band))
    return bands


def initial_estimate(obs: Observation, method: str | MethodPolicy = "paper", *, length_sigmas: float = 2.0,
                     ratio_sigmas: float = 2.0, proportion_weight: float = 1.0) -> LengthsEstimate:
    """Step 2 of Algorithm 2 for an observation: initial lengths, bounds, bands and prior.

    Parameters
    ----------
    obs : Observation
        A parsed observation (:func:`.formats.parse_observation`).
    method : str or MethodPolicy
        One of :data:`.methods.METHODS`, or its policy.
    length_sigmas, ratio_sigmas : float
        Half-widths, in population SDs, of the bounds around the measured lengths (the paper's
        l_j +- sigma_j) and of the covering-ratio bands; :data:`UNMEASURED_SIGMAS` elsewhere.
    proportion_weight : float
        Weight of the proportion prior (pixels per SD) when the method has priors.

    Returns
    -------
    LengthsEstimate
    """
    pol = policy(method)
    st = population_statistics(obs.population)
    warnings: list[str] = []
    if pol.anthropometric:
        L_mm, measured, cadre = _cadre_lengths(obs, st, warnings)
        L0 = L_mm / sk.model_stature(L_mm)
        # the paper's l_j - sigma_j <= l_j <= l_j + sigma_j, widened to length_sigmas
        half = np.where(measured, length_sigmas, UNMEASURED_SIGMAS) * type_values(st.rel_sd)
        ratios = _ratio_bands(L0, measured, st.ratio_stats, ratio_sigmas)
    else:
        L_mm, measured, cadre = np.asarray(st.population.mean, dtype=float), np.zeros(len(sk.LENGTH_TYPES), bool), None
        L0 = L_mm / sk.model_stature(L_mm)
        half = np.full(len(sk.LENGTH_TYPES), FREE_LOG_HALF_WIDTH)
        ratios = []
    base = np.log(type_values(L0))
    mu, W = clicked_proportion_prior(obs.population, frozenset(obs.sites) & frozenset(sk.SITE_CONVENTION_SD))
    return LengthsEstimate(
        lengths0=L0, log_bounds=np.column_stack([base - half, base + half]), ratios=ratios,
        proportion_mean=mu, proportion_whiten=W,
        proportion_weight=proportion_weight if pol.priors else 0.0, measured=measured, cadre=cadre,
        covering=st.covering, ratio_stats=st.ratio_stats, warnings=tuple(warnings))

"""Population statistics, cadre family, covering set and the nearest cadre model.

Barron & Kakadiaris 2001, §3.4 (cadre family), §3.5 (covering set,
Algorithm 1) and the Mahalanobis choice of §4.2.  Step 2 of Algorithm 2
itself (which lengths a click measures, the bounds and bands built on
q*) is :mod:`.lengths`, which uses these.  Pure numpy.  Every length is in millimetres and every length
vector is in :data:`.skeleton.SEGMENTS` order (22 segments).

The population statistics come from ``data/anthropometry.json``, written by
``tools/derive_anthropometry.py`` from the ANSUR II survey; see
``docs/anthropometry.md`` for every formula and approximation.

Overview
--------
>>> pop = load_population("ansur2")
>>> fam = cadre_family(pop)              # 143 stick models, fam.lengths (143, 22)
>>> cov = covering_set(fam)              # Algorithm 1, e.g. cov.names
>>> q = nearest_model(fam, {2: 120.0, 3: 95.0, 5: 150.0}).index   # q* from Table 3 lengths LUA, LLA, LUL
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Mapping

import numpy as np

from . import skeleton
from .errors import PopulationError

__all__ = [
    "POPULATIONS", "DEFAULT_POPULATION", "N_COMPONENTS", "DEFAULT_COVERAGE",
    "TABLE3", "TABLE3_NAMES", "RATIO_PAIRS", "PAPER_COVERING_SET", "POPULATION_LABELS",
    "Population", "CadreFamily", "RatioTable", "CoveringSet", "RatioStats", "NearestModel",
    "load_population", "length_sigma", "definition_sd", "cadre_family", "table3_lengths", "ratio_index",
    "ratio_table", "ratio_selection", "covering_set", "ratio_stats", "nearest_model",
]

#: The populations in ``data/anthropometry.json``: name -> (short label, description), for menus.
POPULATION_LABELS: dict[str, tuple[str, str]] = {
    "ansur2": ("ANSUR II (both sexes)", "US Army ANSUR II, men and women"),
    "ansur2-male": ("ANSUR II men", "US Army ANSUR II, men"),
    "ansur2-female": ("ANSUR II women", "US Army ANSUR II, women"),
}
#: Their names: the one list the parser, the harness's config and the add-on's menu use.
POPULATIONS: tuple[str, ...] = tuple(POPULATION_LABELS)
DEFAULT_POPULATION = "ansur2"

#: Number of principal components kept for the cadre family (§3.4).
N_COMPONENTS = 7
#: Fraction of the population (in the 7-component subspace) enclosed by the
#: hyperellipsoid on which the cadre family lies; see :func:`cadre_family`.
DEFAULT_COVERAGE = 0.95

#: Table 3: the eight lengths l_1..l_8 of §3.5, each a sum of segments.
TABLE3: tuple[tuple[str, ...], ...] = (
    ("UT", "LT"), ("LC",), ("LUA",), ("LLA",), ("LHP",), ("LUL",), ("LLL",), ("LF",),
)
TABLE3_NAMES: tuple[str, ...] = tuple("+".join(t) for t in TABLE3)

#: The 28 pairs (m, n), 1-based, 1 <= m < n <= 8, in the order of the index
#: k = n - m + (m - 1)(8 - m/2) of §3.5 (k = 1..28).
RATIO_PAIRS: tuple[tuple[int, int], ...] = tuple(
    (m, n) for m in range(1, 9) for n in range(m + 1, 9))

#: The covering set printed in §3.5 (with the orientation of §3.5/Table 5).
PAPER_COVERING_SET: tuple[str, ...] = ("LC/(UT+LT)", "LLA/LUA", "LHP/LUA", "LF/LUL", "LF/LLL")

_DATA_FILE = "anthropometry.json"
_SEG_INDEX = {s: i for i, s in enumerate(skeleton.SEGMENT_NAMES)}


# ---------------------------------------------------------------------------
# Population
# ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Population:
    """Mean and covariance of the 22 segment lengths of one population.

    Attributes
    ----------
    name : str
        One of :data:`POPULATIONS`.
    n : int
        Number of subjects the statistics were computed from.
    segments : tuple of str, length 22
        Segment ids, :data:`.skeleton.SEGMENT_NAMES` order.
    mean : ndarray, shape (22,)
        Mean segment lengths in mm (the vector **s** of Eq. 3).
    cov : ndarray, shape (22, 22)
        Covariance in mm^2 (the matrix Sigma of Eq. 3).  Left and right
        segments are equal in every subject (ANSUR measures one side), so
        the rank is 13, the number of length types.
    stature_mean : float
        Mean measured stature in mm.
    definition_sd : ndarray, shape (22,) or None
        Per-segment SD in mm of the length due to the *definition* of its two
        sites (where a joint centre lies relative to the landmark relation
        used to derive it; docs/anthropometry.md §1b).  It is independent of
        the population spread in ``cov`` and of click noise: a length
        uncertainty to add beside the click noise.  ``None`` when built by
        hand without it.
    landmark_mean : ndarray, shape (22,) or None
        The mean of the earlier bony-landmark lengths (acromion-radiale, ...)
        of the same subjects, kept for comparison.
    """

    name: str
    n: int
    segments: tuple[str, ...]
    mean: np.ndarray
    cov: np.ndarray
    stature_mean: float = float("nan")
    definition_sd: np.ndarray | None = None
    landmark_mean: np.ndarray | None = None

    @property
    def sd(self) -> np.ndarray:
        """Per-segment standard deviation in mm, shape (22,)."""
        return np.sqrt(np.diag(self.cov))


def _read_document() -> dict:
    text = None
    try:  # works inside zips and Blender extensions (bl_ext.<repo>.anthropose.estimator)
        from importlib import resources
        text = (resources.files(__package__) / "data" / _DATA_FILE).read_text(encoding="utf-8")
    except Exception:  # pragma: no cover - fall back to the module's directory
        path = Path(__file__).resolve().parent / "data" / _DATA_FILE
        if path.is_file():
            text = path.read_text(encoding="utf-8")
    if text is None:
        raise PopulationError(
            f"the population statistics file data/{_DATA_FILE} is missing from the estimator package; "
            "reinstall Anthropose or regenerate it with tools/derive_anthropometry.py")
    return json.loads(text)


@lru_cache(maxsize=None)
def _document() -> dict:
    return _read_document()


def load_population(name: str = DEFAULT_POPULATION) -> Population:
    """Load the statistics of one population from ``data/anthropometry.json``.

    Parameters
    ----------
    name : str
        ``"ansur2"`` (men and women pooled, default), ``"ansur2-male"`` or
        ``"ansur2-female"``.

    Returns
    -------
    Population
        With ``mean`` shape (22,) and ``cov`` shape (22, 22), in mm.

    Raises
    ------
    PopulationError
        If ``name`` is not one of :data:`POPULATIONS` (the message lists them).
    """
    if not isinstance(name, str) or name not in POPULATIONS:
        raise PopulationError(
            f"unknown population {name!r}: use one of {', '.join(repr(p) for p in POPULATIONS)}")
    doc = _document()
    segs = tuple(doc["segments"])
    if segs != skeleton.SEGMENT_NAMES:
        raise PopulationError(
            "data/anthropometry.json lists the segments in a different order from skeleton.SEGMENTS; "
            "regenerate it with tools/derive_anthropometry.py")
    p = doc["populations"][name]
    mean = np.array(p["mean"], dtype=float)
    cov = np.array(p["cov"], dtype=float)
    extra = {}
    for key, attr in (("definition_sd_mm", "definition_sd"), ("landmark_mean", "landmark_mean")):
        if key in p:
            v = np.array(p[key], dtype=float)
            if v.shape != mean.shape or not np.all(np.isfinite(v)):
                raise PopulationError(f"data/anthropometry.json: {name}.{key} is not 22 finite numbers; "
                                      "regenerate it with tools/derive_anthropometry.py")
            v.setflags(write=False)
            extra[attr] = v
    mean.setflags(write=False)
    cov.setflags(write=False)
    return Population(name=name, n=int(p["n"]), segments=segs, mean=mean, cov=cov,
                      stature_mean=float(p["stature_mean"]), **extra)


def definition_sd(pop: Population) -> np.ndarray:
    """Per-segment SD (mm) of the site definitions, shape (22,), :data:`.skeleton.SEGMENTS` order.

    The length uncertainty of each segment that comes from where its sites
    are defined (joint centres placed from bony landmarks by published
    relations), to be combined with click noise; see
    :attr:`Population.definition_sd`.

    Raises
    ------
    PopulationError
        If ``pop`` carries no definition SD (a hand-built population).
    """
    if pop.definition_sd is None:
        raise PopulationError(
            f"population {pop.name!r} has no definition SD: load it with load_population() "
            "from a data/anthropometry.json written by tools/derive_anthropometry.py")
    return pop.definition_sd


def length_sigma(pop: Population) -> np.ndarray:
    """Per-segment population standard deviation sigma_j in mm, shape (22,).

    The solver's length bounds l_j - sigma_j <= l_j <= l_j + sigma_j (§4.3)
    and the choice of the constrained segment in a ratio (smaller
    mu_j / sigma_j) use these values together with ``pop.mean``.
    """
    return np.sqrt(np.diag(np.asarray(pop.cov, dtype=float)))


# ---------------------------------------------------------------------------
# Cadre family (§3.4)
# ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class CadreFamily:
    """The cadre (boundary) family of §3.4: 2^n + 2n + 1 stick models.

    Attributes
    ----------
    population : Population
        The population it was built from.
    lengths : ndarray, shape (n_models, 22)
        Segment lengths of every model in mm (143 models for n = 7).
    kinds : tuple of str, length n_models
        ``"mean"``, ``"axial"`` or ``"corner"`` per model.
    beta : ndarray, shape (n_models, n_components)
        Coefficients of each model on the scaled axes: model q is
        ``s + beta[q] @ axes``.  Mean: all 0; axial: one entry +-1;
        corner: every entry +-1/sqrt(n).
    eigenvalues : ndarray, shape (n_components,)
        lambda_1 > ... > lambda_n of Sigma, mm^2.
    eigenvectors : ndarray, shape (n_components, 22)
        Unit principal directions e_i (rows), sign fixed so that the
        entry of largest magnitude is positive.
    axes : ndarray, shape (n_components, 22)
        The scaled axes E_i = radius * sqrt(lambda_i) * e_i (mm).
    radius : float
        Mahalanobis radius c of the hyperellipsoid every non-mean model lies
        on: c^2 is the chi-square quantile of ``coverage`` with n dof.
    coverage : float
        Fraction of the (Gaussian) population inside that hyperellipsoid,
        measured in the n-component subspace.
    explained : float
        Fraction of the total variance trace(Sigma) carried by the n axes.
    """

    population: Population
    lengths: np.ndarray
    kinds: tuple[str, ...]
    beta: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    axes: np.ndarray
    radius: float
    coverage: float
    explained: float

    @property
    def n_models(self) -> int:
        return int(self.lengths.shape[0])

    @property
    def mean(self) -> np.ndarray:
        """The population mean (model 0), shape (22,)."""
        return self.lengths[0]


def _cadre_directions(n):
    """The 1 + 2n + 2^n directions of §3.4 in the whitened space: the mean, the axial points ``±e_i`` and the
    corners ``(±1, ..., ±1)/sqrt(n)`` of the hyperellipsoid's circumscribed box, and their kinds."""
    betas, kinds = [np.zeros(n)], ["mean"]
    for i in range(n):
        for sign in (1.0, -1.0):
            b = np.zeros(n)
            b[i] = sign
            betas.append(b)
            kinds.append("axial")
    for j in range(2 ** n):
        bits = np.array([(j >> i) & 1 for i in range(n)])
        betas.append(np.where(bits == 0, 1.0, -1.0) / math.sqrt(n))
        kinds.append("corner")
    return np.array(betas), kinds


def cadre_family(pop: Population, n_components: int = N_COMPONENTS,
                 coverage: float = DEFAULT_COVERAGE) -> CadreFamily:
    """Build the cadre family of §3.4 from a population.

    Principal components of Sigma (Eq. 3) give unit eigenvectors e_i with
    eigenvalues lambda_1 > ... > lambda_n.  The paper's E_i are scaled
    eigenvectors; it does not print the scale.  We use
    ``E_i = c * sqrt(lambda_i) * e_i`` with ``c = sqrt(chi2_n.ppf(coverage))``
    (c = 3.751 for n = 7 and 95 %): then every combination of Eq. (4),
    ``sum alpha_i^2 <= 1``, lies inside the hyperellipsoid
    ``(x - s)^T Sigma^-1 (x - s) <= c^2`` that encloses ``coverage`` of the
    population (in the n-component subspace), and every corner and axial
    model lies on its surface: a family that spans the population's
    extremes as a boundary family should.

    Models, in this order (index q):

    * 0: the mean **s**;
    * 1 .. 2n: the axial points ``s + E_1, s - E_1, s + E_2, ...``;
    * 2n+1 .. 2n+2^n: the corners ``s + sum_i beta_i E_i`` with
      ``beta_i = +1/sqrt(n)`` when bit i of ``j = q - 2n - 1`` is 0 and
      ``-1/sqrt(n)`` when it is 1.

    Parameters
    ----------
    pop : Population
    n_components : int
        Number of principal components (7 in the paper: 143 models).
    coverage : float
        Population fraction enclosed by the family's hyperellipsoid, in (0, 1).

    Returns
    -------
    CadreFamily
        ``lengths`` shape (2^n + 2n + 1, 22).

    Raises
    ------
    PopulationError
        If the covariance has fewer than ``n_components`` distinct positive
        eigenvalues, or a model would have a non-positive length.
    """
    if not isinstance(pop, Population):
        raise PopulationError(f"cadre_family needs a Population (from load_population), not {type(pop).__name__}")
    if not (0.0 < coverage < 1.0):
        raise PopulationError(f"coverage must be in (0, 1), got {coverage!r}")
    n = int(n_components)
    s = np.asarray(pop.mean, dtype=float)
    cov = np.asarray(pop.cov, dtype=float)
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    order = np.argsort(w)[::-1][:n]
    lam, vec = w[order], v[:, order].T.copy()
    if n < 1 or len(lam) < n or lam[-1] <= 0 or np.any(np.diff(lam) >= 0):
        raise PopulationError(
            f"population {pop.name!r}: need {n} distinct positive eigenvalues for the cadre family")
    for i in range(n):  # deterministic sign: largest-magnitude entry positive
        j = int(np.argmax(np.abs(vec[i])))
        if vec[i, j] < 0:
            vec[i] = -vec[i]
    # chi2.ppf(coverage, n) as scipy.special's inverse survival function: importing scipy.stats took 1.8 s of
    # the first estimate (the CLI's start-up, the add-on's first Estimate); scipy.special 0.26 s.  Imported here,
    # not at the top, so that Blender's start-up does not pay for it.
    from scipy.special import chdtri
    c = math.sqrt(chdtri(n, 1.0 - coverage))
    axes = c * np.sqrt(lam)[:, None] * vec
    beta, kinds = _cadre_directions(n)
    lengths = s[None, :] + beta @ axes
    if np.any(lengths <= 0):
        raise PopulationError(f"population {pop.name!r}: a cadre model has a non-positive length; "
                              "lower the coverage")
    for a in (lengths, beta, lam, vec, axes):
        a.setflags(write=False)
    return CadreFamily(population=pop, lengths=lengths, kinds=tuple(kinds), beta=beta,
                       eigenvalues=lam, eigenvectors=vec, axes=axes, radius=c,
                       coverage=float(coverage), explained=float(lam.sum() / np.trace(cov)))


# ---------------------------------------------------------------------------
# Table 3 and the 28 ratios (§3.5)
# ---------------------------------------------------------------------------

def table3_lengths(lengths) -> np.ndarray:
    """The eight Table 3 lengths l_1..l_8 from 22 segment lengths.

    Parameters
    ----------
    lengths : array_like, shape (..., 22)

    Returns
    -------
    ndarray, shape (..., 8)
        UT+LT, LC, LUA, LLA, LHP, LUL, LLL, LF.
    """
    L = np.asarray(lengths, dtype=float)
    return np.stack([sum(L[..., _SEG_INDEX[s]] for s in t) for t in TABLE3], axis=-1)


def ratio_index(m: int, n: int) -> int:
    """The §3.5 index k = n - m + (m - 1)(8 - m/2) of the ratio of l_m and l_n.

    1-based, for 1 <= m < n <= 8; it enumerates the pairs row by row
    ((1,2) -> 1, ..., (1,8) -> 7, (2,3) -> 8, ..., (7,8) -> 28), which is
    the order of :data:`RATIO_PAIRS`.  (§4.2 prints
    ``k = n - m(m-1)(8 - m/2)``: a "+" is lost; taken literally it gives
    k = n for m = 1 (off by one) and negative values for m >= 2.)
    """
    if not (1 <= m < n <= 8):
        raise ValueError(f"need 1 <= m < n <= 8, got m={m}, n={n}")
    k = n - m + (m - 1) * (8 - m / 2)
    return int(round(k))


def _label(t: int) -> str:
    name = TABLE3_NAMES[t]
    return f"({name})" if "+" in name else name


@dataclass(frozen=True, eq=False)
class RatioTable:
    """Table 4: the 28 ratios of every cadre model, with their statistics.

    Attributes
    ----------
    names : tuple of str, length 28
        ``"num/den"``, e.g. ``"LC/(UT+LT)"``; index k - 1.
    pairs : ndarray of int, shape (28, 2)
        (m, n), 1-based Table 3 indices, m < n.
    numerator, denominator : ndarray of int, shape (28,)
        0-based Table 3 index of the numerator / denominator: the segment
        with the smaller / larger population mean (ratios are <= 1 at the mean).
    values : ndarray, shape (n_models, 28)
        r_{k,q}.
    mean, sd : ndarray, shape (28,)
        mu(r_k) and sigma(r_k) over the models (equal weights, ddof = 0,
        the mu[.] of §3.5).
    corr : ndarray, shape (28, 28)
        |correlation| matrix C = [c_ij] of §3.5.
    """

    names: tuple[str, ...]
    pairs: np.ndarray
    numerator: np.ndarray
    denominator: np.ndarray
    values: np.ndarray
    mean: np.ndarray
    sd: np.ndarray
    corr: np.ndarray

    @property
    def weight(self) -> np.ndarray:
        """weight(r_k) = sigma(r_k) / mu(r_k) (Definition 3.1), shape (28,)."""
        return self.sd / self.mean


def _orient(mean8: np.ndarray):
    """Numerator / denominator (0-based) of each pair: smaller mean over larger."""
    num, den = [], []
    for m, n in RATIO_PAIRS:
        if mean8[n - 1] > mean8[m - 1]:
            num.append(m - 1), den.append(n - 1)
        else:
            num.append(n - 1), den.append(m - 1)
    return np.array(num), np.array(den)


def ratio_table(family: CadreFamily) -> RatioTable:
    """Compute Table 4 (the 28 ratios over the cadre family) of §3.5.

    r_{k,q} = l_{m,q} / l_{n,q} if mu(l_n) > mu(l_m), else l_{n,q} / l_{m,q},
    with mu the mean over the family (equal to the population mean).

    Returns
    -------
    RatioTable
        ``values`` shape (n_models, 28).
    """
    L8 = table3_lengths(family.lengths)
    num, den = _orient(L8.mean(axis=0))
    R = L8[:, num] / L8[:, den]
    mu = R.mean(axis=0)
    sd = R.std(axis=0)
    D = R - mu
    C = np.abs((D.T @ D / R.shape[0]) / np.outer(sd, sd))
    names = tuple(f"{_label(a)}/{_label(b)}" for a, b in zip(num, den))
    return RatioTable(names=names, pairs=np.array(RATIO_PAIRS), numerator=num, denominator=den,
                      values=R, mean=mu, sd=sd, corr=C)


# ---------------------------------------------------------------------------
# Covering set (§3.5, Algorithm 1)
# ---------------------------------------------------------------------------

def ratio_selection(weight, corr, pairs, n_lengths: int, rtol: float = 1e-12):
    """Algorithm 1 (Ratio Selection) on explicit inputs.

    Parameters
    ----------
    weight : array_like, shape (K,)
        weight(r_k) = sigma(r_k) / mu(r_k).
    corr : array_like, shape (K, K)
        |correlation| c_kf of the ratios.
    pairs : array_like of int, shape (K, 2)
        The two (0-based) lengths of each ratio.
    n_lengths : int
        Number of lengths (8 in the paper).
    rtol : float
        Goodness values within ``rtol`` (relative) of the maximum count as a
        tie; a tie goes to the lowest index k (deterministic).

    Returns
    -------
    selected : list of int
        0-based ratio indices in the order they were added to B.
    goodness : list of float
        goodness of each selected ratio when it was chosen (step 7).
    care : ndarray, shape (n_lengths,)
        The final care values (all >= 1).

    Notes
    -----
    Definition 3.1: cover(r_k, l_i) = 1 if l_i is a term of r_k, else
    max c_kf over the ratios r_f that contain l_i; degree = sum_i V[k, i];
    goodness = degree / weight.  Steps 8, 13 and 14 are applied as printed:
    care[d] += V[m, d] and V[j, d] := max(0, V[j, d] - care[d]) for the
    ratios not yet in B.  Since V[j, i] is 1 for every ratio containing
    l_i until one of them is chosen, care[i] >= 1 exactly when l_i is a
    term of a chosen ratio: the loop ends with a cover (Definition 3.2,
    Proposition 3.2) and always terminates.
    """
    w = np.asarray(weight, dtype=float)
    C = np.asarray(corr, dtype=float)
    P = np.asarray(pairs, dtype=int)
    K = len(w)
    if P.shape != (K, 2) or C.shape != (K, K) or np.any(w <= 0):
        raise ValueError("ratio_selection: weight (K,), corr (K, K), pairs (K, 2) with positive weights")
    involves = np.zeros((K, n_lengths), dtype=bool)
    involves[np.arange(K), P[:, 0]] = True
    involves[np.arange(K), P[:, 1]] = True
    if not np.all(involves.any(axis=0)):
        raise ValueError("ratio_selection: some length is in no ratio, so no covering set exists")
    # Step 2: V[k, i] = cover(r_k, l_i).
    V = np.empty((K, n_lengths))
    for k in range(K):
        for i in range(n_lengths):
            V[k, i] = 1.0 if involves[k, i] else C[k, involves[:, i]].max()
    care = np.zeros(n_lengths)                      # step 3
    in_b = np.zeros(K, dtype=bool)
    selected, goods = [], []
    while True:                                     # step 4
        rest = np.flatnonzero(~in_b)
        d = V[rest].sum(axis=1)                     # step 5
        g = d / w[rest]                             # step 6
        gmax = g.max()
        m = int(rest[np.flatnonzero(g >= gmax - rtol * abs(gmax))[0]])  # step 7
        a, b = P[m]
        in_b[m] = True                              # step 8
        selected.append(m)
        goods.append(float(g[rest == m][0]))
        care[a] += V[m, a]
        care[b] += V[m, b]
        if np.all(care >= 1.0):                     # step 9
            return selected, goods, care
        rest = np.flatnonzero(~in_b)                # steps 13-14
        V[rest, a] = np.maximum(0.0, V[rest, a] - care[a])
        V[rest, b] = np.maximum(0.0, V[rest, b] - care[b])


@dataclass(frozen=True, eq=False)
class CoveringSet:
    """The covering set B of Algorithm 1.

    Attributes
    ----------
    names : tuple of str
        Selected ratios in selection order, e.g. ``("LLA/LUA", ...)``.
    indices : tuple of int
        Their 0-based indices into ``table.names`` (paper index k - 1).
    goodness : tuple of float
        goodness of each when selected.
    table : RatioTable
        Table 4 of the family.
    """

    names: tuple[str, ...]
    indices: tuple[int, ...]
    goodness: tuple[float, ...]
    table: RatioTable

    def covers(self) -> bool:
        """True if every Table 3 length is a term of a selected ratio (Definition 3.2)."""
        used = set()
        for k in self.indices:
            used.update((int(self.table.numerator[k]), int(self.table.denominator[k])))
        return used == set(range(len(TABLE3)))


def covering_set(family: CadreFamily) -> CoveringSet:
    """Run Algorithm 1 (§3.5) on the family's Table 4.

    Parameters
    ----------
    family : CadreFamily

    Returns
    -------
    CoveringSet
        A cover of the eight Table 3 lengths, deterministic for a given family.
    """
    T = ratio_table(family)
    pairs = np.column_stack([T.numerator, T.denominator])
    sel, good, _ = ratio_selection(T.weight, T.corr, pairs, len(TABLE3))
    return CoveringSet(names=tuple(T.names[k] for k in sel), indices=tuple(sel),
                       goodness=tuple(good), table=T)


@dataclass(frozen=True, eq=False)
class RatioStats:
    """Statistics of selected ratios over the cadre family (for the solver, §4.3).

    Attributes
    ----------
    names : tuple of str, length K
    numerators, denominators : tuple of tuple of str, length K
        Segment ids summed in each numerator / denominator, e.g.
        ``("LC",)`` over ``("UT", "LT")``.
    mean, sd : ndarray, shape (K,)
        mu(r_k) and sigma(r_k) over the cadre models.
    """

    names: tuple[str, ...]
    numerators: tuple[tuple[str, ...], ...]
    denominators: tuple[tuple[str, ...], ...]
    mean: np.ndarray
    sd: np.ndarray


def ratio_stats(family: CadreFamily, names=None) -> RatioStats:
    """Mean and SD over the cadre of the covering ratios (or of ``names``).

    Parameters
    ----------
    family : CadreFamily
    names : sequence of str, optional
        Ratio names as in :attr:`RatioTable.names`; default: the covering set
        of ``family``.

    Returns
    -------
    RatioStats

    Raises
    ------
    PopulationError
        If a name is not one of the 28 ratios.
    """
    T = ratio_table(family)
    if names is None:
        names = covering_set(family).names
    idx = []
    for nm in names:
        if nm not in T.names:
            raise PopulationError(f"unknown ratio {nm!r}: use one of {', '.join(T.names)}")
        idx.append(T.names.index(nm))
    idx = np.array(idx, dtype=int)
    return RatioStats(names=tuple(T.names[k] for k in idx),
                      numerators=tuple(TABLE3[T.numerator[k]] for k in idx),
                      denominators=tuple(TABLE3[T.denominator[k]] for k in idx),
                      mean=T.mean[idx].copy(), sd=T.sd[idx].copy())


# ---------------------------------------------------------------------------
# The nearest cadre model (§4.2)
# ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class NearestModel:
    """The cadre model whose ratios are nearest, by Mahalanobis distance, to observed ones.

    Attributes
    ----------
    index : int
        q* (0-based index into ``family.lengths``).
    ratio_names : tuple of str, length |K|
        The ratios compared, ``"num/den"`` as in :class:`RatioTable`.
    observed : ndarray, shape (|K|,)
        s_k, the ratios of the given lengths.
    model_ratios : ndarray, shape (|K|,)
        r_{k,q*}.
    distance : float
        The minimised Mahalanobis form.
    """

    index: int
    ratio_names: tuple[str, ...]
    observed: np.ndarray
    model_ratios: np.ndarray
    distance: float


def nearest_model(family: CadreFamily, lengths: Mapping[int, float], *, ridge: float = 0.1) -> NearestModel:
    """q* = argmin_q of the Mahalanobis form of §4.2 over the cadre family.

    Parameters
    ----------
    family : CadreFamily
    lengths : mapping of int to float
        0-based Table 3 index -> a length (any unit; only ratios are used), at least two.
    ridge : float
        Relative shrinkage added to the ratio covariance O before inversion,
        ``O + ridge * mean(diag O) * I`` (``ridge=0`` is the paper's form
        exactly).  The p(p-1)/2 ratios of p lengths have only p - 1 degrees
        of freedom, so O is near-singular when p >= 3 and its exact inverse
        is dominated by tiny curvature directions: with 2 % noise on seven
        projected lengths, ``ridge=1e-9`` picks models whose proportions are
        6.3 % off (worse than the mean's 5.4 %), the default 0.1 gives 2.2 %
        (docs/anthropometry.md).  Any ridge keeps the exact-match minimum
        (distance 0) unchanged.

    Returns
    -------
    NearestModel

    Notes
    -----
    With K the ratios among the given lengths, s_k = h_m / h_n oriented like
    r_k (smaller population mean over larger), and

    q* = argmin_q sum_{k in K} (r_{k,q} - s_k) sum_{j in K} v_kj (r_{j,q} - s_j),
    [v_kj] = O^-1,

    O the covariance of {r_{k,q}} over the family (§4.2).  Ties go to the
    lowest q.
    """
    T = ratio_table(family)
    ks = [k for k, (m, n) in enumerate(RATIO_PAIRS) if (m - 1) in lengths and (n - 1) in lengths]
    s = np.array([lengths[T.numerator[k]] / lengths[T.denominator[k]] for k in ks])
    R = T.values[:, ks]                                         # (n_models, |K|)
    D0 = R - R.mean(axis=0)
    O = D0.T @ D0 / R.shape[0]
    O = O + ridge * np.mean(np.diag(O)) * np.eye(len(ks))
    Vinv = np.linalg.inv(O)
    D = R - s
    dist = np.einsum("qk,kj,qj->q", D, Vinv, D)
    q = int(np.flatnonzero(dist <= dist.min() * (1 + 1e-12) + 1e-300)[0])
    return NearestModel(index=q, ratio_names=tuple(T.names[k] for k in ks), observed=s,
                        model_ratios=R[q].copy(), distance=float(dist[q]))

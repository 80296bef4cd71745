"""Accuracy metrics (pure numpy), as the paper defines them where it does.

* ratio PE (Tables 5, 7): ``100 |r_hat - r| / r`` for a length ratio such as ``"LC/(UT+LT)"``.
* angle PE (Table 6): per joint, ``100 ||theta_hat - theta|| / ||theta||`` over the joint's DOF vector (degrees;
  differences wrapped to [-180, 180)).  Undefined (NaN) when the true vector is ~0 unless the estimate matches.
* absolute angle error: per DOF ``|theta_hat - theta|`` in degrees (wrapped).
* PA-MPJPE: mean 3D site error after the best similarity transform (rotation, uniform scale, translation;
  no reflection), in % of stature (both skeletons are in stature units) and in mm at the subject's real size.
* reprojection RMS in pixels.

Metrics on 3D site positions in the camera frame (x right, y up, z toward the camera), for any truth that
gives site positions (the synthetic stick model or a real skeleton's joint centres):

* ``seg_dir_deg``: mean angle between the estimated and the true direction of every segment whose two ends
  are clicked (camera frame, no alignment: what the artist sees through the camera).
* depth-sign pattern: per clicked segment, the sign of its distal-minus-proximal depth; compared only on the
  segments the truth holds at least ``tol_deg`` out of the image plane (nearer the plane, a sign is a coin flip).
* ``depth_spread``: std(z) / RMS std(x, y) of a set of sites (scale-free; the estimate's over the truth's is
  the depth spread ratio).
* limb ratios (:data:`LIMB_RATIOS`): forearm/upper arm, shank/thigh, thigh/upper arm from joint-centre
  distances, each with the left and right lengths averaged.
"""

from __future__ import annotations

import re
from itertools import combinations

import numpy as np

from anthropose_addon.estimator import skeleton as sk
from anthropose_addon.estimator.camera import similarity_align

__all__ = [
    "TABLE3_SEGMENTS", "ratio_value", "table3_ratio_names", "ratio_pe", "angle_pe", "joint_angle_pe",
    "angle_abs_error_deg", "procrustes_align", "pa_mpjpe", "reprojection_rms", "summarize", "MPJPE_SITES",
    "ratio_values", "RatioReference", "population_ratio_reference", "segment_ends", "clicked_segments",
    "seg_dir_deg", "depth_signs", "SIGN_TOLERANCE_DEG", "depth_spread", "LIMB_RATIOS", "limb_ratios", "limb_ratio_pct", "limb_ratio_marked_pct",
]

#: Table 3: the eight segments (l1 = UT+LT) the covering set is chosen from.
TABLE3_SEGMENTS = ("UT+LT", "LC", "LUA", "LLA", "LHP", "LUL", "LLL", "LF")

#: Sites compared in PA-MPJPE: all but lc/rc (they coincide with sp).
MPJPE_SITES = tuple(s for s in sk.SITES if s not in sk.COINCIDENT_SITES)

_TOKEN = re.compile(r"[A-Z]+")


def _term(expr: str, lengths: dict) -> float:
    expr = expr.strip()
    if expr.startswith("(") and expr.endswith(")"):
        expr = expr[1:-1]
    return float(sum(lengths[t.strip()] for t in expr.split("+")))


def ratio_value(name: str, lengths) -> float:
    """Value of a ratio named like ``"LLA/LUA"`` or ``"LC/(UT+LT)"`` for ``lengths`` (dict or (22,) array)."""
    if not isinstance(lengths, dict):
        lengths = dict(zip(sk.SEGMENT_NAMES, np.asarray(lengths, float)))
    num, den = name.split("/", 1)
    return _term(num, lengths) / _term(den, lengths)


def ratio_values(name: str, lengths) -> np.ndarray:
    """Vectorised :func:`ratio_value` over the rows of an (n, 22) array of lengths."""
    L = np.atleast_2d(np.asarray(lengths, float))
    col = {s: L[:, k] for k, s in enumerate(sk.SEGMENT_NAMES)}
    num, den = name.split("/", 1)
    term = lambda e: sum(col[t.strip()] for t in e.strip().strip("()").split("+"))
    return term(num) / term(den)


class RatioReference:
    """The population's distribution of a set of length ratios, for a plausibility test without 3D truth.

    Built by drawing ``n`` subjects from the population Gaussian N(mean, cov) of the 22 lengths (draws with a
    non-positive length are dropped), computing their ratios, and taking the sample mean and covariance.  A ratio
    vector is *plausible* when its squared Mahalanobis distance to that distribution is at most
    ``chi2.ppf(quantile, k)``.  The ratios are not exactly Gaussian, so the threshold's real coverage is measured
    on an independent set of draws and reported as :attr:`coverage` (the share of genuine population members it
    calls plausible).

    Not the cadre family: its 143 models lie on a radius-3.75 hyperellipsoid of 7 principal components, so their
    ratio covariance is ~2x the population's along 3 directions and ~0.01-0.7x along the others; against it only
    ~27 % of population draws fall within the 0.99 quantile.
    """

    def __init__(self, names, population, quantile: float = 0.99, n: int = 20000, seed: int = 20011):
        from scipy.stats import chi2
        self.names = tuple(names)
        self.quantile = float(quantile)
        rng = np.random.default_rng(seed)
        X = rng.multivariate_normal(np.asarray(population.mean, float), np.asarray(population.cov, float), 2 * n)
        X = X[(X > 0).all(axis=1)]
        R = np.column_stack([ratio_values(nm, X) for nm in self.names])
        fit, check = R[: len(R) // 2], R[len(R) // 2:]
        self.mean = fit.mean(axis=0)
        self.cov = np.cov(fit.T)
        self._icov = np.linalg.pinv(self.cov, hermitian=True)
        self.threshold_d2 = float(chi2.ppf(self.quantile, len(self.names)))
        self.coverage = float(np.mean(self.distance2(check) <= self.threshold_d2))
        self.n_draws = int(len(R))

    def distance2(self, ratios) -> np.ndarray:
        D = np.atleast_2d(np.asarray(ratios, float)) - self.mean
        return np.einsum("ij,jk,ik->i", D, self._icov, D)

    def distance(self, ratios) -> float:
        return float(np.sqrt(max(0.0, self.distance2(ratios)[0])))

    def plausible(self, ratios) -> bool:
        return bool(self.distance2(ratios)[0] <= self.threshold_d2)

    def describe(self) -> dict:
        return {"names": list(self.names), "quantile": self.quantile, "threshold_d2": self.threshold_d2,
                "coverage": self.coverage, "n_draws": self.n_draws,
                "mean": self.mean.tolist(), "sd": np.sqrt(np.diag(self.cov)).tolist()}


def population_ratio_reference(names, population, quantile: float = 0.99) -> RatioReference:
    return RatioReference(names, population, quantile)


def table3_ratio_names(mean_lengths) -> list[str]:
    """The 28 ratios of the Table 3 segments, smaller mean over larger mean (§3.5), in the paper's k order."""
    m = dict(zip(sk.SEGMENT_NAMES, np.asarray(mean_lengths, float)))
    val = {s: _term(s, m) for s in TABLE3_SEGMENTS}
    fmt = lambda s: f"({s})" if "+" in s else s
    out = []
    for a, b in combinations(TABLE3_SEGMENTS, 2):
        if val[b] > val[a]:
            out.append(f"{fmt(a)}/{fmt(b)}")
        else:
            out.append(f"{fmt(b)}/{fmt(a)}")
    return out


def ratio_pe(est: float, true: float) -> float:
    """Percentage error of a ratio: 100 |est - true| / true."""
    return float(100.0 * abs(est - true) / abs(true))


def _wrap_deg(d):
    return (np.asarray(d, float) + 180.0) % 360.0 - 180.0


def joint_angle_pe(est_deg, true_deg, eps: float = 1e-9) -> float:
    """Table 6's PE for one joint: 100 ||est - true|| / ||true|| (degrees).  0 when both are 0, NaN if undefined."""
    e, t = np.asarray(est_deg, float), np.asarray(true_deg, float)
    diff = np.linalg.norm(_wrap_deg(e - t))
    nt = np.linalg.norm(t)
    if nt < eps:
        return 0.0 if diff < 1e-6 else float("nan")
    return float(100.0 * diff / nt)


def angle_pe(est: dict, true: dict) -> dict[str, float]:
    """Per joint PE for joint id -> degrees dicts (the estimate format's ``angles``)."""
    return {j: joint_angle_pe(est[j], true[j]) for j in true if j in est}


def angle_abs_error_deg(est: dict, true: dict) -> dict[str, list[float]]:
    """Per joint, per DOF absolute error in degrees (wrapped)."""
    return {j: np.abs(_wrap_deg(np.asarray(est[j], float) - np.asarray(true[j], float))).tolist()
            for j in true if j in est}


def procrustes_align(X, Y):
    """Best similarity transform of ``X`` onto ``Y`` (n, 3): returns the aligned X (no reflection)."""
    return similarity_align(X, Y)(X)


def pa_mpjpe(est_sites, true_sites) -> float:
    """Mean per-site error after similarity alignment of ``est_sites`` onto ``true_sites`` (same units as truth)."""
    A = procrustes_align(est_sites, true_sites)
    return float(np.linalg.norm(A - np.asarray(true_sites, float), axis=1).mean())


def reprojection_rms(uv_est, uv_obs) -> float:
    d = np.asarray(uv_est, float) - np.asarray(uv_obs, float)
    return float(np.sqrt(np.mean(np.sum(d ** 2, axis=-1))))


def summarize(values) -> dict:
    """{"median", "p90", "mean", "n"} of the finite values (None when there are none)."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if v.size == 0:
        return {"median": None, "p90": None, "mean": None, "n": 0}
    return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "mean": float(v.mean()),
            "n": int(v.size)}


# --- 3D site metrics (camera frame) -------------------------------------------------------------------------------
#: A segment the truth holds within this angle of the image plane has no depth sign worth scoring: click noise of
#: a pixel or two flips it (it is also the artist's parallel-mark threshold of the bench).
SIGN_TOLERANCE_DEG = 10.0

def segment_ends(seg: str) -> tuple[str, str]:
    """The clickable sites at the two ends of a segment (lc/rc sit at sp)."""
    return sk.segment_sites(seg)


def clicked_segments(clicked) -> list[str]:
    """Segments whose two (distinct) end sites are both in ``clicked``, in :data:`skeleton.SEGMENTS` order."""
    out = []
    for s in sk.SEGMENT_NAMES:
        a, b = segment_ends(s)
        if a != b and a in clicked and b in clicked:
            out.append(s)
    return out


def _vec(sites: dict, seg: str) -> np.ndarray:
    a, b = segment_ends(seg)
    return np.asarray(sites[b], float) - np.asarray(sites[a], float)


def seg_dir_deg(est_sites: dict, true_sites: dict, segments) -> dict[str, float]:
    """Per segment: the angle (degrees) between the estimated and the true direction (camera frame)."""
    out = {}
    for seg in segments:
        e, t = _vec(est_sites, seg), _vec(true_sites, seg)
        ne, nt = np.linalg.norm(e), np.linalg.norm(t)
        if ne < 1e-12 or nt < 1e-12:
            continue
        out[seg] = float(np.degrees(np.arctan2(np.linalg.norm(np.cross(e, t)), e @ t)))  # exact near 0 and 180
    return out


def depth_signs(sites: dict, segments, tol_deg: float = 0.0) -> dict[str, int]:
    """Per segment: +1 if its distal end is nearer the camera, -1 if farther, 0 within ``tol_deg`` of the
    image plane."""
    out = {}
    for seg in segments:
        d = _vec(sites, seg)
        n = np.linalg.norm(d)
        elev = np.degrees(np.arcsin(min(1.0, abs(d[2]) / n))) if n > 0 else 0.0
        out[seg] = 0 if elev <= tol_deg else (1 if d[2] > 0 else -1)
    return out


def depth_spread(points) -> float:
    """std(z) over the RMS of std(x) and std(y) of an (n, 3) set of points."""
    P = np.asarray(points, float)
    sxy = float(np.sqrt(0.5 * (P[:, 0].var() + P[:, 1].var())))
    return float(P[:, 2].std() / sxy) if sxy > 0 else float("nan")


#: (name, numerator segments, denominator segments): left and right lengths are averaged.
LIMB_RATIOS = (("forearm/upper arm", ("LLA", "RLA"), ("LUA", "RUA")),
               ("shank/thigh", ("LLL", "RLL"), ("LUL", "RUL")),
               ("thigh/upper arm", ("LUL", "RUL"), ("LUA", "RUA")))


def limb_ratios(sites: dict) -> dict[str, float] | None:
    """The :data:`LIMB_RATIOS` from the distances between the sites (None if a site is missing)."""
    try:
        L = {seg: float(np.linalg.norm(_vec(sites, seg))) for _, n, d in LIMB_RATIOS for seg in n + d}
    except KeyError:
        return None
    return {name: (L[n[0]] + L[n[1]]) / (L[d[0]] + L[d[1]]) for name, n, d in LIMB_RATIOS}


def limb_ratio_pct(est: dict | None, true: dict | None) -> float | None:
    """Mean percentage error of the limb ratios ``est`` against ``true`` (dicts from :func:`limb_ratios`)."""
    if not est or not true:
        return None
    return float(np.mean([ratio_pe(est[k], true[k]) for k in true]))


def limb_ratio_marked_pct(est_sites: dict, true_sites: dict, parallel) -> float | None:
    """Mean percentage error of the one-side limb ratios (e.g. LLA/LUA) whose two segments are both marked
    parallel; None when no ratio is marked on either side."""
    errs = []
    for _, num, den in LIMB_RATIOS:
        for n, d in zip(num, den):  # left, then right
            if n in parallel and d in parallel:
                try:
                    r = lambda S: np.linalg.norm(_vec(S, n)) / np.linalg.norm(_vec(S, d))
                    errs.append(ratio_pe(r(est_sites), r(true_sites)))
                except KeyError:
                    continue
    return float(np.mean(errs)) if errs else None

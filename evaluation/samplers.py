"""Samplers for synthetic trials (pure numpy): subjects, poses, cameras, clicks.

Everything here is deterministic given ``numpy.random.Generator`` seeded by ``(seed, trial)``, so a trial can be
regenerated exactly in any worker process and an interrupted run resumes with the same trials.

Units: subject lengths in mm (population statistics); the scene is built in units of the subject's stature
(``skeleton.model_stature(lengths) == 1``), which is also the estimate's unit.
"""

from __future__ import annotations

import math

import numpy as np

from anthropose_addon.estimator import skeleton as sk
from anthropose_addon.estimator.camera import ScaledOrthographic

__all__ = [
    "dof_slices", "sample_subject", "mahalanobis", "sample_pose", "self_intersects", "camera_rotation",
    "fit_camera", "centre_camera", "clickable_sites", "simulate_clicks", "parallel_segments", "TABLE6_DEG",
]

#: Table 6 "Actual" column (degrees), per joint in Table 2 DOF order (our :data:`skeleton.JOINTS` order of DOFs).
TABLE6_DEG: dict[str, tuple[float, ...]] = {
    "at": (0.0, 0.0, 0.0), "sp": (-0.50, -2.00, 0.00), "la": (12.97, -15.37, -63.40), "lc": (12.24, 0.99),
    "le": (41.84,), "lh": (-16.80, 2.14, -2.73), "lk": (0.00,), "ls": (2.50, 36.47, 3.41),
    "lw": (42.67, -39.12, 1.85), "ra": (32.28, 33.54, -50.13), "rc": (11.70, 11.41), "re": (62.74,),
    "rh": (-8.63, -13.40, 63.87), "rk": (129.13,), "rs": (26.20, 31.11, 42.44), "rw": (-5.35, -6.55, -54.53),
    "wt": (0.0, 0.0, 0.0),
}


def dof_slices() -> dict[str, slice]:
    """Joint id -> slice of its DOFs in the (41,) angle vector (``skeleton.DOF_IDS`` order)."""
    out, i = {}, 0
    for j in sk.JOINTS:
        out[j.id] = slice(i, i + len(j.dofs))
        i += len(j.dofs)
    return out


def angles_to_dict(angles_rad) -> dict[str, list[float]]:
    """(41,) radians -> joint id -> degrees (the estimate format's ``angles``)."""
    a = np.degrees(np.asarray(angles_rad, float))
    return {j: a[s].tolist() for j, s in dof_slices().items()}


def angles_from_dict(angles_deg: dict) -> np.ndarray:
    """joint id -> degrees -> (41,) radians; missing joints are NaN."""
    out = np.full(len(sk.DOF_IDS), np.nan)
    for j, s in dof_slices().items():
        if j in angles_deg and angles_deg[j] is not None:
            v = np.asarray(angles_deg[j], float)
            if v.shape == (s.stop - s.start,):
                out[s] = np.radians(v)
    return out


# --- subjects -----------------------------------------------------------------------------------------------------
def mahalanobis(x, mean, cov) -> float:
    """Mahalanobis distance; the covariance may be singular (left = right gives rank 13): pseudo-inverse."""
    d = np.asarray(x, float) - np.asarray(mean, float)
    return float(math.sqrt(max(0.0, d @ np.linalg.pinv(cov, rcond=1e-10, hermitian=True) @ d)))


def sample_subject(kind: str, rng: np.random.Generator, trial: int, population, family=None,
                   max_mahalanobis: float = 3.0, max_tries: int = 10_000) -> dict:
    """A subject's 22 segment lengths (mm).

    ``cadre``: the cadre family's models in turn (trial ``i`` gets model ``i mod 143``).
    ``sampled``: a draw from the population Gaussian N(mean, cov), rejected until its Mahalanobis distance is at
    most ``max_mahalanobis`` (inside that hyperellipsoid).
    """
    mean, cov = np.asarray(population.mean, float), np.asarray(population.cov, float)
    if kind == "cadre":
        L = np.asarray(family.lengths, float)
        q = trial % len(L)
        x = L[q]
        return {"kind": "cadre", "index": int(q), "lengths_mm": x, "mahalanobis": mahalanobis(x, mean, cov)}
    if kind != "sampled":
        raise ValueError(f"unknown subject kind {kind!r}")
    w, V = np.linalg.eigh(cov)
    A = V * np.sqrt(np.clip(w, 0, None))
    for _ in range(max_tries):
        x = mean + A @ rng.standard_normal(len(mean))
        d = mahalanobis(x, mean, cov)
        if d <= max_mahalanobis and np.all(x > 0):
            return {"kind": "sampled", "index": None, "lengths_mm": x, "mahalanobis": d}
    raise RuntimeError(f"no subject inside Mahalanobis {max_mahalanobis} after {max_tries} draws")


# --- poses --------------------------------------------------------------------------------------------------------
# Capsule radii (fraction of stature) for the self-intersection test; internal segments (hip offsets, clavicles,
# eyes) are not bodies.  Each capsule is shortened by SHRINK of its length at both ends so that neighbours meeting
# at a joint do not count.
CAPSULE_RADIUS = {
    "UT": 0.055, "LT": 0.055, "NK": 0.025, "HD": 0.045,
    "LUA": 0.022, "RUA": 0.022, "LLA": 0.018, "RLA": 0.018, "LHD": 0.014, "RHD": 0.014,
    "LUL": 0.035, "RUL": 0.035, "LLL": 0.025, "RLL": 0.025, "LF": 0.018, "RF": 0.018,
}
SHRINK = 0.15
#: Pairs joined through a short internal segment (the hip offset): they touch by construction.
_EXEMPT = ({"LT", "LUL"}, {"LT", "RUL"})


def _capsule_pairs():
    segs = [s for s in sk.SEGMENTS if s.id in CAPSULE_RADIUS]
    canon = sk.canonical_site
    pairs = []
    for a in range(len(segs)):
        for b in range(a + 1, len(segs)):
            A, B = segs[a], segs[b]
            ends_a = {canon(A.proximal), canon(A.distal)}
            ends_b = {canon(B.proximal), canon(B.distal)}
            if ends_a & ends_b or {A.id, B.id} in _EXEMPT:
                continue  # neighbours at a joint
            pairs.append((A.id, B.id))
    return pairs


_PAIRS = None


def _seg_seg_distance(p1, q1, p2, q2) -> np.ndarray:
    """Distance between 3D segments [p1,q1] and [p2,q2], vectorised over the first axis."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    den = a * e - b * b
    s = np.where(den > 1e-12, np.clip((b * f - c * e) / np.where(den > 1e-12, den, 1), 0, 1), 0.0)
    t = (b * s + f) / np.where(e > 1e-12, e, 1)
    # clamp t, recompute s
    t_c = np.clip(t, 0, 1)
    s = np.where(t < 0, np.clip(-c / np.where(a > 1e-12, a, 1), 0, 1),
                 np.where(t > 1, np.clip((b - c) / np.where(a > 1e-12, a, 1), 0, 1), s))
    c1 = p1 + d1 * s[:, None]
    c2 = p2 + d2 * t_c[:, None]
    return np.linalg.norm(c1 - c2, axis=1)


def self_intersects(sites: np.ndarray, stature: float = 1.0) -> list[tuple[str, str]]:
    """Pairs of non-adjacent body capsules that overlap for site positions ``sites`` (25, 3)."""
    global _PAIRS
    if _PAIRS is None:
        _PAIRS = _capsule_pairs()
    P = np.asarray(sites, float)
    ends = {}
    for s in sk.SEGMENTS:
        if s.id in CAPSULE_RADIUS:
            p, q = P[sk.site_index(s.proximal)], P[sk.site_index(s.distal)]
            ends[s.id] = (p + SHRINK * (q - p), q - SHRINK * (q - p))
    A = np.array([ends[a][0] for a, _ in _PAIRS]); Aq = np.array([ends[a][1] for a, _ in _PAIRS])
    B = np.array([ends[b][0] for _, b in _PAIRS]); Bq = np.array([ends[b][1] for _, b in _PAIRS])
    d = _seg_seg_distance(A, Aq, B, Bq)
    rr = np.array([CAPSULE_RADIUS[a] + CAPSULE_RADIUS[b] for a, b in _PAIRS]) * stature
    return [_PAIRS[k] for k in np.flatnonzero(d < rr)]


def limit_box(limits, range_scale: float = 1.0):
    lo, hi = np.asarray(limits.lower, float), np.asarray(limits.upper, float)
    if range_scale < 1.0:
        c = np.clip(0.0, lo, hi)
        lo, hi = c + range_scale * (lo - c), c + range_scale * (hi - c)
    return lo, hi


def sample_pose(kind: str, rng: np.random.Generator, lengths_st, limits, forward, *, range_scale=1.0,
                self_intersection=True, max_attempts=5000, jitter_deg=0.0, mocap=None) -> dict:
    """Joint angles (41,) radians for a subject with stature-unit ``lengths_st``.

    ``uniform``: uniform within every joint limit (optionally a box shrunk by ``range_scale`` toward the rest
    pose), rejecting self-intersecting poses.  ``table6``: the paper's Table 6 "actual" pose (clipped to our
    limits) plus optional Gaussian jitter.  ``rest``: all zeros (clipped).  ``mocap``: a retargeted CMU frame
    (``mocap`` is a :class:`evaluation.bvh.MocapLibrary`); its global orientation is returned as ``root``.
    """
    lo, hi = limit_box(limits, range_scale)
    root = np.eye(3)
    info = {"kind": kind}
    if kind == "uniform":
        for attempt in range(1, max_attempts + 1):
            a = lo + (hi - lo) * rng.random(len(lo))
            if not self_intersection or not self_intersects(forward(lengths_st, a)):
                info["attempts"] = attempt
                break
        else:
            raise RuntimeError(f"no self-intersection-free pose in {max_attempts} attempts")
    elif kind in ("table6", "rest"):
        a = np.zeros(len(lo))
        if kind == "table6":
            for j, s in dof_slices().items():
                a[s] = np.radians(TABLE6_DEG[j])
        if jitter_deg > 0:
            a = a + np.radians(jitter_deg) * rng.standard_normal(len(a))
        a = np.clip(a, limits.lower, limits.upper)
    elif kind == "mocap":
        clip, frame, a, root, resid = mocap.sample(rng, lengths_st)
        info.update({"clip": clip, "frame": int(frame), "fit_rms_deg": float(resid)})
    else:
        raise ValueError(f"unknown pose kind {kind!r}")
    return {"angles": a, "root": root, "info": info}


# --- camera -------------------------------------------------------------------------------------------------------
def _rx(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def camera_rotation(azimuth_deg: float, elevation_deg: float, roll_deg: float) -> np.ndarray:
    """Rotation taking world (body-at-rest) vectors to the camera frame (x right, y up, z toward the camera).

    Azimuth 0 = the subject faces the camera; positive azimuth turns the subject to its left (about +y);
    positive elevation = the camera looks down on the subject; roll turns the image about the optical axis.
    """
    return _rz(math.radians(roll_deg)) @ _rx(math.radians(elevation_deg)) @ _ry(math.radians(azimuth_deg))


def centre_camera(sites_cam: np.ndarray, image, scale: float) -> ScaledOrthographic:
    """The camera of ``scale`` px per stature that puts the figure's bounding box at the image centre."""
    W, H = image
    x, y = sites_cam[:, 0], sites_cam[:, 1]
    tx = W / 2 - scale * (x.max() + x.min()) / 2
    ty = H / 2 + scale * (y.max() + y.min()) / 2
    return ScaledOrthographic(scale, (tx, ty))


def fit_camera(sites_cam: np.ndarray, image, margin_px: float) -> tuple[float, float, float]:
    """Scale (px per stature) and translation so the figure fills the image within the margin, centred."""
    W, H = image
    x, y = sites_cam[:, 0], sites_cam[:, 1]
    w, h = max(x.max() - x.min(), 1e-6), max(y.max() - y.min(), 1e-6)
    s = min((W - 2 * margin_px) / w, (H - 2 * margin_px) / h)
    tx, ty = centre_camera(sites_cam, image, s).translation
    return float(s), float(tx), float(ty)


# --- clicks -------------------------------------------------------------------------------------------------------
def clickable_sites(sites=None) -> list[str]:
    """Sites a user can click: the paper's 23 minus lc/rc (they sit at sp) plus the vertex, unless listed."""
    if sites:
        return list(sites)
    return list(sk.CLICKABLE_SITES)


def simulate_clicks(uv_true: dict, rng, noise_px: float, occlusion: float, never_occlude=("wt",),
                    body_hidden=()) -> tuple[dict, list]:
    """Noisy clicks for the visible sites: the sites in ``body_hidden`` (see :func:`self_occluded_sites`) are
    hidden, and each other site with probability ``occlusion``; ``never_occlude`` sites are always clicked."""
    clicks, hidden = {}, []
    for s, p in uv_true.items():
        if s not in never_occlude and s in body_hidden:
            hidden.append(s)
            continue
        if s not in never_occlude and occlusion > 0 and rng.random() < occlusion:
            hidden.append(s)
            continue
        clicks[s] = (np.asarray(p, float) + noise_px * rng.standard_normal(2)).tolist()
    return clicks, hidden


def said_click_sd(observation_cfg: dict, noise_px: float) -> dict:
    """The observation's ``click_sd_px`` when the config's ``[observation] give_click_sd`` says to give it (the
    noise's SD, as an artist who knows it would); nothing for exact clicks or when not asked.  Merge it in."""
    return {"click_sd_px": noise_px} if observation_cfg["give_click_sd"] and noise_px > 0 else {}


def body_spheres(lengths, sites_cam, samples: int = 16) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The stand-in body of the renders (``anthropose_addon.blender.rig.add_body_mesh``: per segment a tapered
    cylinder with a sphere at each end, radii a fraction of the segment length) as a union of spheres along each
    segment, radii interpolated: centres (n, 3), radii (n,), segment index (n,).

    ``lengths``: (22,) segment lengths; ``sites_cam``: (n_sites, 3) sites, same units.
    """
    from anthropose_addon.blender.rig import _BODY_RADII  # the one definition of the stand-in body's radii
    P, L = np.asarray(sites_cam, float), np.asarray(lengths, float)
    t = np.linspace(0.0, 1.0, samples)
    C, R, K = [], [], []
    for k, seg in enumerate(sk.SEGMENTS):
        f0, f1 = _BODY_RADII.get(seg.id, (0.1, 0.1))
        if f0 <= 0:
            continue
        r0, r1 = f0 * L[k], f1 * L[k]
        if seg.id == "HD":
            r0 = r1 = max(r0, r1)
        a, b = P[sk.site_index(seg.proximal)], P[sk.site_index(seg.distal)]
        C.append(a + t[:, None] * (b - a))
        R.append(r0 + t * (r1 - r0))
        K.append(np.full(samples, k))
    return np.concatenate(C), np.concatenate(R), np.concatenate(K)


def site_radii(lengths) -> dict[str, float]:
    """Each site's own body radius: the largest stand-in radius of the segments that end there."""
    from anthropose_addon.blender.rig import _BODY_RADII
    out: dict[str, float] = {}
    for k, seg in enumerate(sk.SEGMENTS):
        f0, f1 = _BODY_RADII.get(seg.id, (0.1, 0.1))
        if seg.id == "HD":
            f0 = f1 = max(f0, f1)
        for site, f in ((seg.proximal, f0), (seg.distal, f1)):
            out[site] = max(out.get(site, 0.0), f * float(lengths[k]))
    return out


def self_occluded_sites(sites_cam, lengths, names=None) -> list[str]:
    """Sites the body hides from the camera (camera frame: z toward the camera; orthographic view along -z).

    A site is a ball of its own body radius (:func:`site_radii`); its skin point toward the camera,
    ``p + r_site z``, is hidden when the view ray from it toward the camera passes through another part of the
    stand-in body (:func:`body_spheres`).  Spheres that overlap the site's own ball are its own flesh and never
    hide it; the rest of its own segments still can (a forearm pointing at the camera hides its wrist).
    """
    P, L = np.asarray(sites_cam, float), np.asarray(lengths, float)
    C, R, _ = body_spheres(L, P)
    rs = site_radii(L)
    out = []
    for n in (names if names is not None else sk.SITES):
        p = P[sk.site_index(n)]
        r = rs.get(n, 0.0)
        q = p + np.array([0.0, 0.0, r])
        own = np.linalg.norm(C - p, axis=1) < R + r
        d2 = ((C[:, :2] - q[:2]) ** 2).sum(axis=1)
        inside = d2 < R ** 2
        front = C[:, 2] + np.sqrt(np.clip(R ** 2 - d2, 0.0, None)) > q[2]
        if np.any(inside & front & ~own):
            out.append(n)
    return out


def parallel_segments(sites_cam, clicked, threshold_deg: float, eligible=None) -> list[str]:
    """Segments within ``threshold_deg`` of the image plane whose two end sites are clicked (a careful user).

    ``sites_cam``: (25, 3) in :data:`skeleton.SITES` order, or a dict site -> (3,) (a real skeleton's sites).
    """
    canon = sk.canonical_site
    if isinstance(sites_cam, dict):
        pos = {n: np.asarray(p, float) for n, p in sites_cam.items()}
        sites_cam = np.array([pos.get(canon(n), np.full(3, np.nan)) for n in sk.SITES])
    out = []
    for s in sk.SEGMENTS:
        if eligible and s.id not in eligible:
            continue
        a, b = canon(s.proximal), canon(s.distal)
        if a not in clicked or b not in clicked or a == b:
            continue
        d = sites_cam[sk.site_index(s.distal)] - sites_cam[sk.site_index(s.proximal)]
        n = np.linalg.norm(d)
        if n < 1e-9:
            continue
        if math.degrees(math.asin(min(1.0, abs(d[2]) / n))) <= threshold_deg:
            out.append(s.id)
    return out

"""The real-data development bench: real skeletons' joint centres as the truth, random views, clicks, anchors.

Truth
    The ``bench`` side of ``evaluation/data/mocap_split.toml`` (read from there, never restated), clips the
    priors never saw.  Each frame's 3D joint centres come from BVH forward kinematics
    (:func:`evaluation.bvh.global_transforms`) of the clip's own skeleton and are mapped to the estimator's site
    ids (:data:`SITE_MAPS`); they are not our stick model.

    * ``cmu_bvh_3dsmax``: each CMU subject's own calibrated skeleton (units of 0.056444 m).  These BVH files lack
      the thorax bone (../shared/data/PROVENANCE-mocap-2d.md): the neck base and the clavicles sit one thorax
      length too low.  The fix-up: every joint below Chest2 in the hierarchy (lowerneck, Neck, Head, the collars
      and both arms) is shifted by that frame's upperback vector Chest -> Chest2, i.e. along the spine by the
      subject's upperback length (the ASF thorax is that long to 0.2 % on subject 55: 2.310 vs 2.307).
      The wrist bone is dropped the same way (``lhand`` at offset 0 from ``LeftWrist``, the end of the radius):
      :func:`wrist_fixed` restores it along the radius, :data:`WRIST_OVER_RADIUS` of its length (forearm /
      upper arm then 0.949 over the 27 subjects, the joint-centre model 0.955; docs/anthropometry.md §8).
      The head and hand bones are templates, not the vertex and the knuckle: :data:`AXIS_SITES`.
    * ``cmu_diverse``: one retargeted dummy skeleton (Reallusion "Motion Dummy Male", centimetres), poses only:
      its proportions are not a person's (hip-to-shoulder height over thigh + shank 0.52 at rest; the CMU
      subjects' own skeletons 0.56-0.70).  With ``bench.diverse_skeletons = "subjects"`` (the default) each case
      re-poses the dummy's frame onto a real skeleton, one of the ``cmu_bvh_3dsmax`` clips of the same side of the
      split drawn per case (:meth:`BenchLibrary.reposed`): every edge of the site tree keeps the dummy's
      direction and takes the donor's length, so the bench measures people's proportions in these poses and
      scores their limb ratios.  ``"dummy"`` keeps the dummy's own lengths (not scored for limb ratios).  Mapping per
      mocap/cmu_diverse/PROVENANCE.md; the sternal notch ``sp`` is the midpoint of the two clavicle joints; the
      skeleton has no head-top joint, so the vertex ``vx`` is placed along the head bone's local +y (the rig's
      head axis; within 10 deg of the mean head "up" over the upright frames of 01_01).
    * :data:`AXIS_SITES` (both families): a site with no faithful joint is placed from another site along a bone's
      axis at the estimator's population-mean length for that segment (``HD_fraction * stature`` for the vertex).

    Stature (the unit of every error): a documented proxy, the same for both families: the straightened chain
    ankle height + shank + thigh + |pelvis centre - waist| + |waist - sp| + |sp - at| + |at - vx|, with the
    ankle height 0.039 of stature (Drillis & Contini 1966) and each non-rigid distance (waist-sp, sp-at) its
    95th percentile over the clip's sampled frames (the upright spine).  Head-top-to-floor heights are not used:
    in these clips people hop, climb and sit.

Cases
    Frames are taken every ``bench.frame_step_s`` seconds of each clip (consecutive cases are not near
    duplicates) and shuffled with the seed.  Case ``c`` gets a random scaled-orthographic view
    (:func:`samplers.camera_rotation` over the config's azimuth/elevation/roll ranges; world y up) at
    ``bench.person_px`` pixels per stature, centred in the image, and one draw of ``observation.noise_px``
    noise per site.  Trial ``i`` is case ``i // G`` under group ``i % G`` of the G = click sets x marks
    factors, so the groups are paired: the same frame, view and noise.

Click sets: ``lsp`` = :data:`keypoints.LSP_JOINT_SITES` (the estimator's one LSP definition); ``full`` = every
clickable site the skeleton supplies.  Marks: none, or every segment of ``parallel.segments`` whose two ends are
clicked and which the truth holds within ``parallel.threshold_deg`` of the image plane (an artist's marks).
"""

from __future__ import annotations

import functools
import tomllib
from pathlib import Path

import numpy as np

from anthropose_addon.estimator import skeleton as sk
from anthropose_addon.estimator.camera import ScaledOrthographic

from . import anchors as A
from . import samplers as S
from .config import REPO, ConfigError, resolve

__all__ = ["SPLIT_FILE", "bench_clips", "SITE_MAPS", "Clip", "BenchLibrary", "thorax_fixed", "click_sets",
           "groups", "make_case", "run_case", "anchor_estimate", "ANKLE_HEIGHT_FRACTION", "SITE_PARENT"]

SPLIT_FILE = REPO / "evaluation" / "data" / "mocap_split.toml"
#: Metres per BVH unit, per family.
UNIT_M = {"cmu_bvh_3dsmax": (1.0 / 0.45) * 2.54 / 100, "cmu_diverse": 0.01}
#: Ankle height over stature (Drillis & Contini 1966), for the stature proxy.
ANKLE_HEIGHT_FRACTION = 0.039

#: Site -> BVH joint name, or a tuple of joints whose midpoint is the site.
SITE_MAPS: dict[str, dict[str, str | tuple[str, ...]]] = {
    "cmu_bvh_3dsmax": {
        "wt": "Hips", "sp": "lowerneck", "at": "Head",
        "ls": "LeftShoulder", "rs": "RightShoulder", "le": "LeftElbow", "re": "RightElbow",
        "lw": "LeftWrist", "rw": "RightWrist",
        "lh": "LeftHip", "rh": "RightHip", "lk": "LeftKnee", "rk": "RightKnee",
        "la": "LeftAnkle", "ra": "RightAnkle", "lf": "LeftToe_end", "rf": "RightToe_end",
    },
    "cmu_diverse": {
        "wt": "CC_Base_Waist", "sp": ("CC_Base_L_Clavicle", "CC_Base_R_Clavicle"), "at": "CC_Base_Head",
        "ly": "CC_Base_L_Eye", "ry": "CC_Base_R_Eye",
        "ls": "CC_Base_L_Upperarm", "rs": "CC_Base_R_Upperarm", "le": "CC_Base_L_Forearm",
        "re": "CC_Base_R_Forearm", "lw": "CC_Base_L_Hand", "rw": "CC_Base_R_Hand",
        "lhd": "CC_Base_L_Mid1", "rhd": "CC_Base_R_Mid1",
        "lh": "CC_Base_L_Thigh", "rh": "CC_Base_R_Thigh", "lk": "CC_Base_L_Calf", "rk": "CC_Base_R_Calf",
        "la": "CC_Base_L_Foot", "ra": "CC_Base_R_Foot", "lf": "CC_Base_L_MidToe1_end", "rf": "CC_Base_R_MidToe1_end",
    },
}
#: Sites a skeleton has no faithful joint for, placed from another site along one of its bones at the
#: population-mean length of the segment between them (a fraction of stature): site -> (from site, axis), the axis
#: a pair of joints (the unit vector from the first to the second) or one joint (its local +y).
#:
#: * the vertex: the CMU head bone ends 0.06 statures above the head joint, at the headband markers (the
#:   population's tragion-vertex is 0.076); the dummy has no head-top joint.  Its local +y is the rig's head axis.
#: * the knuckle (CMU): the hand bones are one template scaled by the hand (fingers/hand 0.806, thumb/hand 1.158
#:   in all 29 files); wrist -> LFingers is 0.022 statures, half a real wrist-knuckle (0.048).
AXIS_SITES: dict[str, dict[str, tuple[str, str | tuple[str, str]]]] = {
    "cmu_bvh_3dsmax": {"vx": ("at", ("Head", "Head_end")), "lhd": ("lw", ("LeftWrist", "LFingers")),
                       "rhd": ("rw", ("RightWrist", "RFingers"))},
    "cmu_diverse": {"vx": ("at", "CC_Base_Head")},
}
#: Families whose skeleton is the subject's own (proportions are ground truth).
OWN_SKELETON = ("cmu_bvh_3dsmax",)

#: The bench's site tree, from the one skeleton: each site's parent (the proximal end of the segment it ends),
#: the coincident clavicle roots read as ``sp`` and the derived pelvis centre skipped (the hips hang from ``wt``).
SITE_PARENT: dict[str, str] = {
    seg.distal: sk.canonical_site(seg.proximal) if seg.proximal != "pv" else "wt"
    for seg in sk.SEGMENTS if seg.distal != "pv"}
#: The pelvis' sites below the waist: a re-posed frame takes them as one rigid body (:meth:`BenchLibrary.reposed`).
PELVIS = ("lh", "rh")


def bench_clips(split_file: Path = SPLIT_FILE, side: str = "bench") -> dict[str, list[str]]:
    """One side of the split (``bench``: held out; ``prior``: the priors' clips, for tuning): family folder ->
    clip names (the lists only; ``description`` etc. out), families the bench can read only."""
    clips = tomllib.loads(Path(split_file).read_text())[side]
    return {k: list(v) for k, v in clips.items() if isinstance(v, list) and k in SITE_MAPS}


def _subtree(bvh, root: str, inclusive: bool) -> list[int]:
    """Indices of ``root``'s descendants (and ``root`` itself if ``inclusive``), hierarchy order."""
    r = bvh.index(root)
    below = {r} if inclusive else set()
    for k, j in enumerate(bvh.joints):  # joints come in hierarchy order: a parent precedes its children
        if j.parent == r or j.parent in below:
            below.add(k)
    return sorted(below)


def thorax_fixed(bvh, P: np.ndarray) -> np.ndarray:
    """Restore the cgspeed 3dsMax BVH's missing thorax: shift every descendant of Chest2 by Chest -> Chest2.

    ``P``: (n_frames, n_joints, 3) global positions of ``bvh``; returns a corrected copy.
    """
    c2, c1 = bvh.index("Chest2"), bvh.index("Chest")
    Q = P.copy()
    Q[:, _subtree(bvh, "Chest2", inclusive=False)] += (P[:, c2] - P[:, c1])[:, None, :]
    return Q


#: The CMU ASF wrist bone (``lwrist``: the forearm's twist, dof ``ry``, along the radius) is this fraction of
#: the radius; the cgspeed BVH drops it (``lhand`` at offset 0 from ``LeftWrist``), as it drops the thorax.
WRIST_OVER_RADIUS = 0.5


def wrist_fixed(bvh, P: np.ndarray) -> np.ndarray:
    """Restore the cgspeed 3dsMax BVH's missing wrist bones: shift ``LeftWrist`` (and ``RightWrist``) and
    everything below it along the forearm by :data:`WRIST_OVER_RADIUS` of the radius (Elbow -> Wrist).

    Without it the "wrist" is the end of the radius, 0.63 upper arms from the elbow on the 27 subjects, where
    no joint-centre relation puts it (de Leva 1996: 0.95); with it, 0.95 (docs/anthropometry.md §8).
    """
    Q = P.copy()
    for side in ("Left", "Right"):
        radius = P[:, bvh.index(side + "Wrist")] - P[:, bvh.index(side + "Elbow")]
        Q[:, _subtree(bvh, side + "Wrist", inclusive=True)] += WRIST_OVER_RADIUS * radius[:, None, :]
    return Q


class Clip:
    """The sampled frames of one bench clip as site positions (metres, BVH world axes, y up)."""

    def __init__(self, family: str, path: Path, step_s: float):
        from .bvh import global_transforms, read_bvh
        b = read_bvh(path)
        self.family, self.name = family, Path(path).stem
        step = max(1, int(round(step_s / b.frame_time)))
        self.frames = np.arange(0, len(b.frames), step)
        P, R = global_transforms(b, self.frames)
        if family == "cmu_bvh_3dsmax":
            P = wrist_fixed(b, thorax_fixed(b, P))
        P = P * UNIT_M[family]
        sites = {}
        for site, j in SITE_MAPS[family].items():
            sites[site] = np.mean([P[:, b.index(x)] for x in j], axis=0) if isinstance(j, tuple) else P[:, b.index(j)]
        seg = lambda a, c: np.linalg.norm(sites[c] - sites[a], axis=-1)
        pv = 0.5 * (sites["lh"] + sites["rh"])
        legs = 0.5 * (seg("la", "lk") + seg("ra", "rk") + seg("lk", "lh") + seg("rk", "rh"))
        chain = (np.percentile(legs, 95) + np.percentile(np.linalg.norm(sites["wt"] - pv, axis=-1), 95)
                 + np.percentile(seg("wt", "sp"), 95) + np.percentile(seg("sp", "at"), 95))
        # the head's length is the population's (vx is axis-placed in both families): stature solves
        # chain + f_hd * stature = (1 - ankle height) * stature
        f_hd = A.population_edge_length("ansur2", "at", "vx")
        self.stature_m = float(chain / (1.0 - ANKLE_HEIGHT_FRACTION - f_hd))
        for site, (start, ax) in AXIS_SITES.get(family, {}).items():
            v = P[:, b.index(ax[1])] - P[:, b.index(ax[0])] if isinstance(ax, tuple) else R[:, b.index(ax)][:, :, 1]
            v = v / np.linalg.norm(v, axis=-1, keepdims=True)
            sites[site] = sites[start] + A.population_edge_length("ansur2", start, site) * self.stature_m * v
        self.site_names = [s for s in sk.SITES if s in sites]
        self.index = {s: j for j, s in enumerate(self.site_names)}           # site -> its column of ``sites``
        self.sites = np.stack([sites[s] for s in self.site_names], axis=1)   # (n_frames, n_sites, 3)
        self.own_skeleton = family in OWN_SKELETON

    @functools.cached_property
    def median_lengths(self) -> dict[str, float]:
        """Each site's median distance from its :data:`SITE_PARENT` over the sampled frames (statures)."""
        ix = self.index
        return {s: float(np.median(np.linalg.norm(self.sites[:, ix[s]] - self.sites[:, ix[p]], axis=-1)
                                   / self.stature_m)) for s, p in SITE_PARENT.items() if s in ix and p in ix}

    def __len__(self):
        return len(self.frames)


class BenchLibrary:
    """Every bench clip's sampled frames, and the shuffled case pool (clip index, sample index)."""

    def __init__(self, cfg: dict):
        data = resolve(cfg["data_dir"])
        split = bench_clips(side=cfg["bench"]["split"])
        self.clips: list[Clip] = []
        for fam in cfg["bench"]["sources"]:
            folder = data / "mocap" / fam
            for name in split.get(fam, []):
                f = folder / f"{name}.bvh"
                if not f.is_file():
                    raise FileNotFoundError(f"bench clip {f} is missing: the bench needs ../shared/data/mocap "
                                            f"(see evaluation/data/mocap_split.toml)")
                self.clips.append(Clip(fam, f, cfg["bench"]["frame_step_s"]))
        pool = [(c, k) for c, clip in enumerate(self.clips) for k in range(len(clip))]
        rng = np.random.default_rng([cfg["seed"], 9])
        self.pool = [pool[j] for j in rng.permutation(len(pool))]
        # the real skeletons a dummy frame may be re-posed onto: each own-skeleton clip, its median lengths
        # (Clip.median_lengths) and its pelvis (wt -> lh, wt -> rh: one rigid body in the CMU skeletons) in statures
        self.donors: list[tuple[Clip, dict[str, float], np.ndarray]] = []
        if cfg["bench"]["diverse_skeletons"] == "subjects":
            for clip in self.clips:
                if clip.own_skeleton:
                    ix = clip.index
                    pelvis = (clip.sites[0, [ix[s] for s in PELVIS]] - clip.sites[0, ix["wt"]]) / clip.stature_m
                    self.donors.append((clip, clip.median_lengths, pelvis))

    def reposed(self, clip: Clip, k: int, donor: int) -> np.ndarray:
        """Frame ``k`` of a dummy ``clip`` on the real skeleton of donor ``donor``, in statures of the donor.

        Each site is placed from its :data:`SITE_PARENT` along the dummy's direction, at the donor's median length
        times the dummy's length in this frame over its median (a spine that bends shortens as the dummy's
        does; a rigid bone keeps the donor's length).  The pelvis is the donor's, rigid, turned onto the dummy's
        (:func:`~anthropose_addon.estimator.camera.kabsch` of its two hip directions): the dummy's waist sits
        higher above its hips, and its directions would narrow a donor's hips.  Sites the donor has no length
        for (the eyes) keep the dummy's offset in statures.  Returns (n_sites, 3) positions in
        ``clip.site_names`` order.
        """
        from anthropose_addon.estimator.camera import kabsch
        _, L, pelvis = self.donors[donor]
        ix, own = clip.index, clip.median_lengths
        D = clip.sites[k] / clip.stature_m
        W = {"wt": D[ix["wt"]]}
        R, _ = kabsch(pelvis, D[[ix[s] for s in PELVIS]] - D[ix["wt"]], centre=False)
        W.update({s: W["wt"] + R @ v for s, v in zip(PELVIS, pelvis)})
        for s in clip.site_names:   # sk.SITES order: a parent precedes its children
            if s in W:
                continue
            p = SITE_PARENT[s]
            v = D[ix[s]] - D[ix[p]]
            if s in L:
                v = v * (L[s] / own[s])
            W[s] = W[p] + v
        return np.stack([W[s] for s in clip.site_names])

    def case(self, c: int):
        ci, k = self.pool[c % len(self.pool)]
        return self.clips[ci], k


def click_sets(name: str, available) -> list[str]:
    """The sites clicked under click set ``name`` (``lsp`` or ``full``), among the skeleton's ``available``."""
    from anthropose_addon.estimator.keypoints import LSP_JOINT_SITES
    if name == "lsp":
        missing = [s for s in LSP_JOINT_SITES if s not in available]
        if missing:
            raise ValueError(f"the skeleton supplies no {missing} for the LSP click set")
        return list(LSP_JOINT_SITES)
    if name == "full":
        return [s for s in sk.CLICKABLE_SITES if s in available]
    raise ValueError(f"unknown click set {name!r}")


def groups(cfg: dict) -> list[tuple[str, bool]]:
    """The factor combinations (click set, marks) in trial order."""
    return [(c, m) for m in cfg["bench"]["marks"] for c in cfg["bench"]["click_sets"]]


def group_name(click_set: str, marks: bool) -> str:
    return f"{click_set}/{'marks' if marks else 'no marks'}"


def make_case(cfg: dict, i: int, lib: BenchLibrary) -> dict:
    """Trial ``i``: truth (stature units, camera frame), clicks, marks and the observation."""
    G = groups(cfg)
    c, (cset, marks) = i // len(G), G[i % len(G)]
    clip, k = lib.case(c)
    rng = np.random.default_rng([cfg["seed"], c])
    cc, oc = cfg["camera"], cfg["observation"]
    az = rng.uniform(*cc["azimuth_deg"]); el = rng.uniform(*cc["elevation_deg"]); ro = rng.uniform(*cc["roll_deg"])
    R = S.camera_rotation(az, el, ro)
    W = clip.sites[k] / clip.stature_m
    skeleton, own, stature_m = clip.name, clip.own_skeleton, clip.stature_m
    if not clip.own_skeleton and lib.donors:   # its own stream: the view and the noise stay those of "dummy"
        d = int(np.random.default_rng([cfg["seed"], c, 1]).integers(len(lib.donors)))
        W = lib.reposed(clip, k, d)
        donor = lib.donors[d][0]
        skeleton, own, stature_m = donor.name, True, donor.stature_m
    P = (W - W.mean(axis=0)) @ R.T
    truth = dict(zip(clip.site_names, P))
    s = float(cfg["bench"]["person_px"])
    Wd, Hd = cc["image"]
    cam = S.centre_camera(P, (Wd, Hd), s)
    D = float(cc["distance_statures"])
    focal = s * D     # s pixels per stature at the centre, D statures away
    if D > 0:   # a pinhole camera D statures from the person's centre, its axis through the image centre
        cam = ScaledOrthographic(cam.scale, cam.translation, focal_px=focal, principal=(Wd / 2.0, Hd / 2.0))
    uv = cam.project(P)
    tx, ty = (float(v) for v in cam.translation)
    noise_px = float(oc["noise_px"] if not isinstance(oc["noise_px"], list) else oc["noise_px"][c % len(oc["noise_px"])])
    noise = noise_px * rng.standard_normal(uv.shape)   # one draw per site: the groups share it
    sites = click_sets(cset, clip.site_names)
    uv_true = {n: uv[clip.site_names.index(n)].tolist() for n in sites}
    clicks = {n: (uv[clip.site_names.index(n)] + noise[clip.site_names.index(n)]).tolist() for n in sites}
    par = S.parallel_segments(truth, clicks, cfg["parallel"]["threshold_deg"], cfg["parallel"]["segments"]) \
        if marks else []
    obs = {"format": "anthropose.observation/1", "image": {"width": Wd, "height": Hd}, "landmarks": clicks,
           "parallel": par, "population": cfg["population"]}
    if D > 0 and cc["give_focal"]:
        obs["image"]["focal_px"] = focal
    obs.update(S.said_click_sd(oc, noise_px))
    return {"index": i, "case": c, "group": group_name(cset, marks), "click_set": cset, "marks": marks,
            "noise_px": noise_px, "source": clip.family, "clip": clip.name, "frame": int(clip.frames[k]),
            "skeleton": skeleton, "stature_mm": 1000.0 * stature_m, "truth_sites": truth, "own_skeleton": own,
            "camera": {"scale": s, "translation": [tx, ty], "rotation": R.tolist(),
                       "azimuth_deg": az, "elevation_deg": el, "roll_deg": ro, "distance_statures": D},
            "uv_true": uv_true, "hidden": [], "observation": obs}


def anchor_estimate(method: str, obs: dict, t: dict, population: str) -> dict:
    """The anchors of :mod:`evaluation.anchors` for trial ``t`` (they may read its truth: signs, lengths)."""
    lm = obs["landmarks"]
    truth = t["truth_sites"]
    if method == "flat":
        return A.flat(lm)
    sign = lambda a, b: 1 if truth[b][2] - truth[a][2] >= 0 else -1
    if method == "taylor_true_signs":
        return A.taylor(lm, lambda a, b: A.population_edge_length(population, a, b), sign, method)
    if method == "taylor_true_signs_lengths":
        return A.taylor(lm, lambda a, b: float(np.linalg.norm(np.asarray(truth[b]) - np.asarray(truth[a]))),
                        sign, method)
    raise ValueError(f"unknown anchor {method!r}")


def run_case(cfg: dict, i: int, ctx) -> dict:
    """Generate, estimate and score bench trial ``i``; the JSON row."""
    from .trial import run_methods, score_estimate
    t = make_case(cfg, i, ctx.bench)
    res = run_methods(cfg, t["observation"], score=lambda est: score_estimate(est, t, ctx),
                      anchor=lambda m, obs: anchor_estimate(m, obs, t, cfg["population"]))
    return {"trial": i, "case": t["case"], "group": t["group"], "click_set": t["click_set"], "marks": t["marks"],
            "noise_px": t["noise_px"], "source": t["source"],
            "pose": {"kind": "bench", "clip": f"{t['source']}/{t['clip']}", "frame": t["frame"],
                     "skeleton": t["skeleton"]},
            "subject": {"kind": t["source"], "index": None, "mahalanobis": None, "stature_mm": t["stature_mm"]},
            "camera": {k: t["camera"][k] for k in ("scale", "azimuth_deg", "elevation_deg", "roll_deg")},
            "n_landmarks": len(t["observation"]["landmarks"]), "hidden": [],
            "parallel": t["observation"]["parallel"],
            "methods": {m: {k: v for k, v in r.items() if not k.startswith("_")} for m, r in res.items()}}

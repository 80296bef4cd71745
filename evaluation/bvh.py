"""A small BVH reader and a retargeting of CMU mocap frames onto our stick model through bone directions.

Retargeting: for one frame we compute the global direction of each mapped bone in the BVH (e.g. the left upper
arm = LeftShoulder -> LeftElbow), then fit our 41 joint angles plus a global rotation so that our segments point
the same way (least squares on unit-vector differences with ``kinematics.forward``, bounded by the joint limits,
with a small pull toward the rest pose for what directions cannot see: forearm pronation, head axial rotation).
Only directions are used, so the subject keeps its own lengths.

Three skeleton families (``MAPPINGS``): the cgspeed 3dsMax-friendly and DAZ-friendly CMU conversions, and the
Reallusion CC "Motion Dummy Male" of ``cmu_diverse/`` (one retargeted skeleton for every clip: its angles are
the subject's movement, its lengths are the dummy's; see that folder's PROVENANCE.md).

The cgspeed CMU BVH files lack the thorax bone (../shared/data/PROVENANCE-mocap-2d.md): the neck and the
clavicles sit ~13 cm too low.  Directions of the *intact* bones are still right, so the neck and the clavicle
directions are taken from their own bones (lowerneck -> Head, LeftCollar -> LeftShoulder), never from
Chest2 -> Head, and the upper torso from Hips -> Chest2.  Lengths of the BVH skeleton are never used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from anthropose_addon.estimator import skeleton as sk
from anthropose_addon.estimator.camera import kabsch
from anthropose_addon.estimator.kinematics import KINEMATICS

__all__ = ["BvhJoint", "Bvh", "read_bvh", "global_transforms", "global_positions", "MAPPINGS", "bone_directions",
           "MocapLibrary", "retarget", "retarget_frames"]


@dataclass
class BvhJoint:
    name: str
    parent: int
    offset: np.ndarray
    channels: list[str] = field(default_factory=list)
    channel_start: int = 0


@dataclass
class Bvh:
    joints: list[BvhJoint]
    frames: np.ndarray  # (n_frames, n_channels)
    frame_time: float
    path: str = ""

    def index(self, name: str) -> int:
        for i, j in enumerate(self.joints):
            if j.name == name:
                return i
        raise KeyError(f"{self.path}: no joint {name!r}")


def read_bvh(path) -> Bvh:
    """Parse a BVH file: hierarchy (End Sites become joints named ``<parent>_end``) and motion."""
    text = Path(path).read_text()
    head, _, motion = text.partition("MOTION")
    tok = head.split()
    joints: list[BvhJoint] = []
    stack: list[int] = []
    nch = 0
    i = 0
    pending = None
    while i < len(tok):
        t = tok[i]
        if t in ("ROOT", "JOINT"):
            pending = BvhJoint(tok[i + 1], stack[-1] if stack else -1, np.zeros(3))
            i += 2
        elif t == "End":
            parent = stack[-1]
            pending = BvhJoint(joints[parent].name + "_end", parent, np.zeros(3))
            i += 2
        elif t == "{":
            joints.append(pending)
            stack.append(len(joints) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            joints[stack[-1]].offset = np.array([float(x) for x in tok[i + 1:i + 4]])
            i += 4
        elif t == "CHANNELS":
            n = int(tok[i + 1])
            j = joints[stack[-1]]
            j.channels = tok[i + 2:i + 2 + n]
            j.channel_start = nch
            nch += n
            i += 2 + n
        else:
            i += 1
    lines = motion.strip().splitlines()
    n_frames = int(lines[0].split(":")[1])
    ft = float(lines[1].split(":")[1])
    data = np.array([[float(x) for x in ln.split()] for ln in lines[2:2 + n_frames] if ln.strip()])
    if data.shape[1] != nch:
        raise ValueError(f"{path}: {data.shape[1]} values per frame, hierarchy declares {nch} channels")
    return Bvh(joints, data, ft, str(path))


def _axis_rot(axis: str, deg: np.ndarray) -> np.ndarray:
    t = np.radians(deg)
    c, s = np.cos(t), np.sin(t)
    R = np.zeros(t.shape + (3, 3))
    a = "XYZ".index(axis)
    b, d = [k for k in range(3) if k != a]
    R[..., a, a] = 1
    R[..., b, b] = c
    R[..., d, d] = c
    R[..., b, d] = -s
    R[..., d, b] = s
    if axis == "Y":  # keep the right-handed sign for Y (z -> x)
        R[..., b, d] = s
        R[..., d, b] = -s
    return R


def global_transforms(bvh: Bvh, frames=None) -> tuple[np.ndarray, np.ndarray]:
    """Global joint positions (n_frames, n_joints, 3) and rotations (n_frames, n_joints, 3, 3), BVH units and axes."""
    F = bvh.frames if frames is None else bvh.frames[np.atleast_1d(frames)]
    n = len(F)
    Rg = np.zeros((len(bvh.joints), n, 3, 3))
    P = np.zeros((len(bvh.joints), n, 3))
    for k, j in enumerate(bvh.joints):
        R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        pos = np.zeros((n, 3))
        for c, name in enumerate(j.channels):
            v = F[:, j.channel_start + c]
            if name.endswith("rotation"):
                R = R @ _axis_rot(name[0].upper(), v)
            elif name.endswith("position"):
                pos[:, "XYZ".index(name[0].upper())] = v
        if j.parent < 0:
            P[k] = j.offset + pos
            Rg[k] = R
        else:
            P[k] = P[j.parent] + np.einsum("nij,j->ni", Rg[j.parent], j.offset)
            Rg[k] = Rg[j.parent] @ R
    return np.transpose(P, (1, 0, 2)), np.transpose(Rg, (1, 0, 2, 3))


def global_positions(bvh: Bvh, frames=None) -> np.ndarray:
    """Global joint positions (n_frames, n_joints, 3), BVH units and axes."""
    return global_transforms(bvh, frames)[0]


#: Our segment -> (BVH start joint, BVH end joint) per skeleton family.  "LHP" stands for the hip line
#: (right hip -> left hip), which fixes the pelvis orientation.
MAPPINGS: dict[str, dict[str, tuple[str, str]]] = {
    "cmu_3dsmax": {
        "LHP": ("RightHip", "LeftHip"),
        "UT": ("Hips", "Chest2"), "NK": ("lowerneck", "Head"), "HD": ("Head", "Head_end"),
        "LC": ("LeftCollar", "LeftShoulder"), "RC": ("RightCollar", "RightShoulder"),
        "LUA": ("LeftShoulder", "LeftElbow"), "RUA": ("RightShoulder", "RightElbow"),
        "LLA": ("LeftElbow", "LeftWrist"), "RLA": ("RightElbow", "RightWrist"),
        "LHD": ("LeftWrist", "LFingers"), "RHD": ("RightWrist", "RFingers"),
        "LUL": ("LeftHip", "LeftKnee"), "RUL": ("RightHip", "RightKnee"),
        "LLL": ("LeftKnee", "LeftAnkle"), "RLL": ("RightKnee", "RightAnkle"),
        "LF": ("LeftAnkle", "LeftToe_end"), "RF": ("RightAnkle", "RightToe_end"),
    },
    "cmu_daz": {
        "LHP": ("rThigh", "lThigh"),
        "UT": ("abdomen", "neck"), "NK": ("neck", "head"), "HD": ("head", "head_end"),
        "LC": ("lCollar", "lShldr"), "RC": ("rCollar", "rShldr"),
        "LUA": ("lShldr", "lForeArm"), "RUA": ("rShldr", "rForeArm"),
        "LLA": ("lForeArm", "lHand"), "RLA": ("rForeArm", "rHand"),
        "LHD": ("lHand", "lMid1"), "RHD": ("rHand", "rMid1"),
        "LUL": ("lThigh", "lShin"), "RUL": ("rThigh", "rShin"),
        "LLL": ("lShin", "lFoot"), "RLL": ("rShin", "rFoot"),
        "LF": ("lFoot", "lFoot_end"), "RF": ("rFoot", "rFoot_end"),
    },
    # The Reallusion CC "Motion Dummy Male" of cmu_diverse/ (its PROVENANCE.md gives the joints and this
    # mapping).  The spine is Waist -> Spine01 -> Spine02 and the neck a real chain NeckTwist01 -> 02 -> Head;
    # the Twist/ShareBone helpers are leaves and place nothing.  The head has no end site (the eyes sit
    # forward of and only ~8 cm above the atlas-level Head joint, 45 deg off the skull's vertical), so the
    # head's direction is the Head joint's own local +Y axis ("+y"), which is its skull vertical: it points
    # up when the neck does on standing frames, and the eye line is at a fixed 45 deg from it on every frame.
    "cmu_reallusion": {
        "LHP": ("CC_Base_R_Thigh", "CC_Base_L_Thigh"),
        "UT": ("CC_Base_Waist", "CC_Base_NeckTwist01"), "NK": ("CC_Base_NeckTwist01", "CC_Base_Head"),
        "HD": ("CC_Base_Head", "+y"),
        "LC": ("CC_Base_L_Clavicle", "CC_Base_L_Upperarm"), "RC": ("CC_Base_R_Clavicle", "CC_Base_R_Upperarm"),
        "LUA": ("CC_Base_L_Upperarm", "CC_Base_L_Forearm"), "RUA": ("CC_Base_R_Upperarm", "CC_Base_R_Forearm"),
        "LLA": ("CC_Base_L_Forearm", "CC_Base_L_Hand"), "RLA": ("CC_Base_R_Forearm", "CC_Base_R_Hand"),
        "LHD": ("CC_Base_L_Hand", "CC_Base_L_Mid1"), "RHD": ("CC_Base_R_Hand", "CC_Base_R_Mid1"),
        "LUL": ("CC_Base_L_Thigh", "CC_Base_L_Calf"), "RUL": ("CC_Base_R_Thigh", "CC_Base_R_Calf"),
        "LLL": ("CC_Base_L_Calf", "CC_Base_L_Foot"), "RLL": ("CC_Base_R_Calf", "CC_Base_R_Foot"),
        # ankle -> ball of the foot (the toe joints flex, so their tips would move the foot)
        "LF": ("CC_Base_L_Foot", "CC_Base_L_ToeBase"), "RF": ("CC_Base_R_Foot", "CC_Base_R_ToeBase"),
    },
}

#: A mapping's end named by a local axis instead of a joint: the direction is that axis of the start joint.
_AXES = {"+x": (0, 1.0), "-x": (0, -1.0), "+y": (1, 1.0), "-y": (1, -1.0), "+z": (2, 1.0), "-z": (2, -1.0)}


def family_of(bvh: Bvh) -> str:
    names = {j.name for j in bvh.joints}
    if "Chest2" in names:
        return "cmu_3dsmax"
    if "abdomen" in names:
        return "cmu_daz"
    if "CC_Base_Hip" in names:
        return "cmu_reallusion"
    raise ValueError(f"{bvh.path}: unknown BVH skeleton (not CMU 3dsMax, DAZ or Reallusion CC joint names)")


def bone_directions(bvh: Bvh, frames=None) -> tuple[list[str], np.ndarray]:
    """Unit directions (n_frames, n_mapped, 3) of the mapped bones; our segment ids in that order."""
    fam = MAPPINGS[family_of(bvh)]
    segs, pairs = [], []
    for seg, (a, b) in fam.items():
        try:
            pairs.append((bvh.index(a), b if b in _AXES else bvh.index(b)))
            segs.append(seg)
        except KeyError:
            continue
    P, Rg = global_transforms(bvh, frames)
    D = np.stack([Rg[:, a, :, _AXES[b][0]] * _AXES[b][1] if b in _AXES else P[:, b] - P[:, a]
                  for a, b in pairs], axis=1)
    D /= np.maximum(np.linalg.norm(D, axis=-1, keepdims=True), 1e-12)
    return segs, D


def _rotvec_to_matrix(v):
    th = float(np.linalg.norm(v))
    if th < 1e-12:
        return np.eye(3)
    k = v / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def _matrix_to_rotvec(R):
    c = max(-1.0, min(1.0, (np.trace(R) - 1) / 2))
    th = math.acos(c)
    if th < 1e-9:
        return np.zeros(3)
    if abs(th - math.pi) < 1e-6:
        w, V = np.linalg.eigh((R + np.eye(3)) / 2)
        return V[:, -1] * th
    return th / (2 * math.sin(th)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def _kabsch(A, B):
    """Rotation R minimising sum ||R a - b||^2 for rows of A, B (directions: not centred)."""
    return kabsch(A, B, centre=False)[0]


def retarget(segs: list[str], dirs: np.ndarray, lengths_st, limits, forward, reg: float = 0.05,
             restarts: int = 4, tol_deg: float = 5.0, warm=None):
    """Fit (41,) angles and a root rotation so our segments point along ``dirs`` (n_mapped, 3) in BVH axes.

    Returns ``(angles, root, rms_deg)``; ``rms_deg`` is the RMS angle between fitted and target bone directions.
    Starts from the rest pose, then (while the residual is worse than ~``tol_deg`` per bone) from up to
    ``restarts`` deterministic poses in the middle half of the limit box; the best fit wins.  ``warm``, an
    ``(angles, root)`` result of a nearby frame of the same clip, is tried first instead of the rest pose (a
    clip read frame by frame then costs a few iterations a frame).
    """
    from scipy.optimize import least_squares

    rest = {s.id: sk.REST_DIRECTION[s.id] for s in sk.SEGMENTS}
    # the root: align the rest hip line and upper torso with the targets
    k_hp, k_ut = segs.index("LHP"), segs.index("UT")
    R0 = _kabsch(np.array([rest["LHP"], rest["UT"]]), np.array([dirs[k_hp], dirs[k_ut]]))
    idx = [(sk.site_index(sk.segment(s).proximal), sk.site_index(sk.segment(s).distal)) for s in segs]
    lo, hi = np.asarray(limits.lower, float), np.asarray(limits.upper, float)
    L = np.asarray(lengths_st, float)

    def model_dirs(x):
        P = forward(L, x[3:], _rotvec_to_matrix(x[:3]))
        D = np.array([P[b] - P[a] for a, b in idx])
        return D / np.maximum(np.linalg.norm(D, axis=1, keepdims=True), 1e-12)

    def res(x):
        return np.concatenate([(model_dirs(x) - dirs).ravel(), reg * x[3:]])

    ia, ib = np.array([a for a, _ in idx]), np.array([b for _, b in idx])

    def jac(x):
        # analytic in the 41 angles (kinematics' revolute-chain Jacobian through the normalisation of each
        # bone vector); central differences in the 3 root parameters only
        P, _, axes, pivots = KINEMATICS.evaluate(L, x[3:], _rotvec_to_matrix(x[:3]), jacobian=True)
        V = P[ib] - P[ia]
        n = np.maximum(np.linalg.norm(V, axis=1), 1e-12)
        U = V / n[:, None]
        G = KINEMATICS.angle_jacobian(P[None], axes[None], pivots[None])[0]            # (41, 25, 3)
        dV = G[:, ib] - G[:, ia]                                                          # (41, m, 3)
        dU = (dV - U[None] * np.einsum("kmi,mi->km", dV, U)[..., None]) / n[None, :, None]
        J = np.zeros((3 * len(idx) + len(lo), 3 + len(lo)))
        J[:3 * len(idx), 3:] = dU.transpose(1, 2, 0).reshape(3 * len(idx), len(lo))
        J[3 * len(idx):, 3:] = reg * np.eye(len(lo))
        h = 1e-6
        for c in range(3):
            e = np.zeros_like(x)
            e[c] = h
            J[:3 * len(idx), c] = ((model_dirs(x + e) - model_dirs(x - e)) / (2 * h)).ravel()
        return J

    span = hi - lo
    bounds = (np.r_[-np.inf * np.ones(3), lo], np.r_[np.inf * np.ones(3), hi])

    def solve(a0, root=R0):
        x0 = np.concatenate([_matrix_to_rotvec(root), np.clip(a0, lo + 1e-6 * span, hi - 1e-6 * span)])
        return least_squares(res, x0, jac=jac, bounds=bounds, max_nfev=200, xtol=1e-6, ftol=1e-6)

    # from the rest pose; when that ends in a poor local minimum (a limb pinned at a bound, e.g. an arm reaching
    # across the chest), restart from a few deterministic poses spread over the limit box and keep the best
    r = solve(np.zeros_like(lo)) if warm is None else solve(np.asarray(warm[0], float), np.asarray(warm[1], float))
    if warm is not None and 2 * r.cost > (math.radians(tol_deg) ** 2) * len(segs):
        r2 = solve(np.zeros_like(lo))
        if r2.cost < r.cost:
            r = r2
    starts = np.random.default_rng(0).random((restarts, len(lo)))
    for u in starts:
        if 2 * r.cost <= (math.radians(tol_deg) ** 2) * len(segs):
            break
        r2 = solve(lo + 0.25 * span + 0.5 * span * u)
        if r2.cost < r.cost:
            r = r2
    D = model_dirs(r.x)
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", D, dirs), -1, 1)))
    return r.x[3:], _rotvec_to_matrix(r.x[:3]), float(np.sqrt(np.mean(ang ** 2)))


def retarget_frames(segs: list[str], dirs: np.ndarray, lengths_st, limits, reg: float = 0.05, max_iter: int = 60,
                    restarts: int = 2, tol_deg: float = 5.0):
    """:func:`retarget` for many frames at once: one batched, bounded Levenberg-Marquardt over all of them.

    The same objective as :func:`retarget` (unit-vector differences of the mapped bones plus ``reg`` times the
    angles), the joint limits as hard bounds (a bound whose gradient points outward is held for the step, and
    steps are clipped into the box), the root rotation updated on the left by ``exp([w]x)``; all derivatives
    analytic (:class:`~anthropose_addon.estimator.kinematics.Kinematics`).  Frames still worse than ~``tol_deg``
    per bone are solved again from ``restarts`` deterministic poses in the middle half of the limit box and
    from their neighbouring frame's result; the best fit of each frame wins.

    Parameters
    ----------
    segs : list of str
        Our segment ids of the mapped bones (from :func:`bone_directions`).
    dirs : ndarray, shape (n, m, 3)
        Target unit directions of those bones, BVH axes, one row per frame.
    lengths_st : array_like, shape (22,)
        Segment lengths of the stick model (only their ratios matter).
    limits : JointLimits

    Returns
    -------
    angles : ndarray, shape (n, 41)
    root : ndarray, shape (n, 3, 3)
    rms_deg : ndarray, shape (n,)
        RMS angle between fitted and target bone directions.
    """
    from anthropose_addon.estimator.kinematics import cross

    dirs = np.asarray(dirs, float)
    n, m = dirs.shape[:2]
    lo, hi = np.asarray(limits.lower, float), np.asarray(limits.upper, float)
    span = hi - lo
    L = np.broadcast_to(np.asarray(lengths_st, float), (n, len(sk.SEGMENTS)))
    ia = np.array([sk.site_index(sk.segment(s).proximal) for s in segs])
    ib = np.array([sk.site_index(sk.segment(s).distal) for s in segs])
    k_hp, k_ut = segs.index("LHP"), segs.index("UT")
    rest = np.array([sk.REST_DIRECTION["LHP"], sk.REST_DIRECTION["UT"]])
    R_init = np.array([_kabsch(rest, np.array([d[k_hp], d[k_ut]])) for d in dirs])
    nd = len(lo)

    def fit(theta, R, lanes):
        Lb, D = L[lanes], dirs[lanes]

        def cost_and_parts(theta, R, jac):
            out = KINEMATICS.evaluate_batch(Lb, theta, R, jacobian=jac)
            P = out[0]
            V = P[:, ib] - P[:, ia]
            nrm = np.maximum(np.linalg.norm(V, axis=-1), 1e-12)
            U = V / nrm[..., None]
            r = np.concatenate([(U - D).reshape(len(theta), -1), reg * theta], axis=1)
            cost = 0.5 * (r ** 2).sum(1)
            if not jac:
                return cost, r, None
            _, _, axes, pivots = out
            G = KINEMATICS.angle_jacobian(P, axes, pivots)                           # (b, 41, 25, 3)
            eye = np.eye(3)
            Groot = cross(eye[None, :, None, :], P[:, None, :, :])                   # (b, 3, 25, 3): w x p
            Gall = np.concatenate([Groot, G], axis=1)                                # (b, 44, 25, 3)
            dV = Gall[:, :, ib] - Gall[:, :, ia]                                     # (b, 44, m, 3)
            dU = (dV - U[:, None] * np.einsum("bkmi,bmi->bkm", dV, U)[..., None]) / nrm[:, None, :, None]
            J = np.zeros((len(theta), 3 * m + nd, 3 + nd))
            J[:, :3 * m] = dU.transpose(0, 2, 3, 1).reshape(len(theta), 3 * m, 3 + nd)
            J[:, 3 * m:, 3:] = reg * np.eye(nd)
            return cost, r, J

        lam = np.full(len(theta), 1e-3)
        done = np.zeros(len(theta), dtype=bool)
        cost, r, J = cost_and_parts(theta, R, True)
        for _ in range(max_iter):
            g = np.einsum("bri,br->bi", J, r)
            held = np.zeros_like(g, dtype=bool)
            held[:, 3:] = ((theta <= lo + 1e-9) & (g[:, 3:] > 0)) | ((theta >= hi - 1e-9) & (g[:, 3:] < 0))
            Jf = np.where(held[:, None, :], 0.0, J)
            H = np.einsum("bri,brj->bij", Jf, Jf)
            gf = np.where(held, 0.0, g)
            A = H + lam[:, None, None] * (np.eye(3 + nd) * (1.0 + np.einsum("bii->bi", H)[:, :, None]))
            step = -np.linalg.solve(A, gf[..., None])[..., 0]
            th_new = np.clip(theta + step[:, 3:], lo, hi)
            R_new = np.array([_rotvec_to_matrix(w) for w in step[:, :3]]) @ R
            c_new, r_new, J_new = cost_and_parts(th_new, R_new, True)
            ok = c_new < cost
            gain = cost - np.where(ok, c_new, cost)
            theta = np.where(ok[:, None], th_new, theta)
            R = np.where(ok[:, None, None], R_new, R)
            r = np.where(ok[:, None], r_new, r)
            J = np.where(ok[:, None, None], J_new, J)
            cost = np.where(ok, c_new, cost)
            lam = np.clip(np.where(ok, lam / 3, lam * 4), 1e-9, 1e8)
            done |= (ok & (gain < 1e-9 * (1 + cost))) | (lam >= 1e8)
            if done.all():
                break
        P = KINEMATICS.evaluate_batch(Lb, theta, R, jacobian=False)[0]
        U = P[:, ib] - P[:, ia]
        U /= np.maximum(np.linalg.norm(U, axis=-1, keepdims=True), 1e-12)
        ang = np.degrees(np.arccos(np.clip(np.einsum("bmi,bmi->bm", U, D), -1, 1)))
        return theta, R, np.sqrt(np.mean(ang ** 2, axis=1)), cost

    allf = np.arange(n)
    theta, R, rms, cost = fit(np.zeros((n, nd)), R_init.copy(), allf)
    starts = np.random.default_rng(0).random((restarts, nd))
    for trial in range(restarts + 1):
        bad = np.flatnonzero(rms > tol_deg)
        if not bad.size:
            break
        if trial == 0:          # from the neighbouring frame's fit (a clip changes little between samples)
            nb = np.clip(bad - 1, 0, n - 1)
            nb = np.where(rms[nb] <= tol_deg, nb, np.clip(bad + 1, 0, n - 1))
            th0, R0 = theta[nb], R[nb]
        else:
            th0 = np.broadcast_to(lo + 0.25 * span + 0.5 * span * starts[trial - 1], (bad.size, nd)).copy()
            R0 = R_init[bad].copy()
        t2, R2, rms2, c2 = fit(th0, R0, bad)
        better = c2 < cost[bad]
        idx = bad[better]
        theta[idx], R[idx], rms[idx], cost[idx] = t2[better], R2[better], rms2[better], c2[better]
    return theta, R, rms


class MocapLibrary:
    """The clips of some folders, read lazily; ``sample`` picks a clip and a frame and retargets it."""

    def __init__(self, folders, limits, forward, clips=()):
        self.files = []
        for f in folders:
            self.files += sorted(Path(f).glob("*.bvh"))
        if clips:
            want = set(clips)
            self.files = [p for p in self.files if p.stem in want or p.name in want]
        if not self.files:
            raise FileNotFoundError(f"no BVH files in {', '.join(map(str, folders))}")
        self.limits, self.forward = limits, forward
        self._cache: dict[int, tuple[list[str], np.ndarray]] = {}

    def directions(self, k):
        if k not in self._cache:
            self._cache[k] = bone_directions(read_bvh(self.files[k]))
        return self._cache[k]

    def sample(self, rng, lengths_st):
        k = int(rng.integers(len(self.files)))
        segs, D = self.directions(k)
        f = int(rng.integers(len(D)))
        angles, root, rms = retarget(segs, D[f], lengths_st, self.limits, self.forward)
        return f"{self.files[k].parent.name}/{self.files[k].stem}", f, angles, root, rms

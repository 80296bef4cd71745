"""Derive the pose prior (``anthropose_addon/estimator/data/pose_prior.json``) from CMU motion capture.

The estimator uses it only to *rank* hypotheses that fit the clicks equally well (which way a forearm
points, which knee branch is natural), never to pull a fitted pose.  It is a per-DOF Gaussian
(mean, standard deviation) of the joint angles of real movement, retargeted onto the stick model.

The clips used are a fixed split: the run / jump / reach clips of ``cmu_bvh_daz`` and the three styled
walks ``131_0*`` of ``cmu_bvh_3dsmax``.  The other 3dsMax walks (other subjects) are kept out, so the
``mocap`` evaluation config can measure on movement the prior never saw.

    .venv/bin/python tools/derive_pose_prior.py [MOCAP_DIR] [-o OUT] [--every N] [--check]

MOCAP_DIR defaults to ``../shared/data/mocap``.  ``--check`` compares with the committed file.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from anthropose_addon.estimator import anthropometry as an, kinematics, skeleton as sk  # noqa: E402
from anthropose_addon.estimator.limits import joint_limits  # noqa: E402
from evaluation import bvh  # noqa: E402

PRIOR_CLIPS = ("cmu_bvh_daz/02_03.bvh", "cmu_bvh_daz/02_04.bvh", "cmu_bvh_daz/09_01.bvh", "cmu_bvh_daz/13_10.bvh",
               "cmu_bvh_daz/13_11.bvh", "cmu_bvh_daz/13_39.bvh", "cmu_bvh_daz/14_07.bvh",
               "cmu_bvh_3dsmax/131_01.bvh", "cmu_bvh_3dsmax/131_02.bvh", "cmu_bvh_3dsmax/131_03.bvh")
#: Standard deviations are floored: the clips cover some movement, not all a photo can show.
SD_FLOOR_DEG = 10.0
OUT = REPO / "anthropose_addon/estimator/data/pose_prior.json"


def derive(mocap_dir: Path, every: int = 60) -> dict:
    lim = joint_limits()
    mean = an.load_population("ansur2").mean
    L = mean / sk.model_stature(mean)
    angles, used = [], []
    for rel in PRIOR_CLIPS:
        clip = bvh.read_bvh(mocap_dir / rel)
        frames = list(range(0, clip.frames.shape[0], every))
        segs, D = bvh.bone_directions(clip, frames)
        n = 0
        for k in range(len(frames)):
            a, _, rms = bvh.retarget(segs, D[k], L, lim, kinematics.forward)
            if rms < 10.0:            # a poor retarget says nothing about people
                angles.append(a)
                n += 1
        used.append({"clip": rel, "frames": n})
        print(f"{rel}: {n} frames", file=sys.stderr)
    A = np.degrees(np.array(angles))
    sd = np.maximum(A.std(axis=0), SD_FLOOR_DEG)
    return {
        "format": "anthropose.pose-prior/1",
        "description": "Per-DOF Gaussian of joint angles (degrees) of CMU motion capture retargeted onto the stick "
                       "model; used only to rank equally good hypotheses.",
        "source": "CMU Graphics Lab Motion Capture Database (mocap.cs.cmu.edu), cgspeed BVH conversions; "
                  "retargeted by tools/derive_pose_prior.py through bone directions (evaluation/bvh.py)",
        "clips": used,
        "every_nth_frame": every,
        "n_frames": int(len(A)),
        "sd_floor_deg": SD_FLOOR_DEG,
        "dofs": list(sk.DOF_IDS),
        "mean_deg": [round(float(v), 3) for v in A.mean(axis=0)],
        "sd_deg": [round(float(v), 3) for v in sd],
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mocap_dir", nargs="?", default=str(REPO.parent / "shared/data/mocap"))
    p.add_argument("-o", "--output", default=str(OUT))
    p.add_argument("--every", type=int, default=60, help="use every N-th frame (default 60: 0.5 s at 120 fps)")
    p.add_argument("--check", action="store_true", help="compare with the committed file instead of writing")
    a = p.parse_args(argv)
    doc = derive(Path(a.mocap_dir), a.every)
    if a.check:
        old = json.loads(Path(a.output).read_text())
        ok = old["dofs"] == doc["dofs"] and np.allclose(old["mean_deg"], doc["mean_deg"], atol=1e-2) \
            and np.allclose(old["sd_deg"], doc["sd_deg"], atol=1e-2)
        print("matches" if ok else "DIFFERS")
        return 0 if ok else 1
    Path(a.output).write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {a.output}: {doc['n_frames']} frames", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

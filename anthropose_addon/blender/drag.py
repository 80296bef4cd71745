"""The rig following a dragged landmark (Place Landmarks): warm re-solves of the shown estimate.

While a landmark is dragged, every mouse move re-solves from the pose on the rig
(``estimate(observation, warm_start=<that hypothesis>)``, the estimator's warm
path) and re-poses the existing armature and camera: no object is created, no
bone resized (that takes edit mode, slower than the solve), nothing selected.
On release the operator stores the last good estimate and applies it in full
(bones sized too) as one undo step.  A re-solve that fails, or fits the clicks
far worse than the pose the drag started from, is refused: the rig keeps its
last good pose and the landmark still goes where the artist put it.

A mouse move's re-solve takes :data:`LIVE_ITER` iterations from the last pose (each move starts where the
previous one ended, so the rig converges as the drag goes on); the release re-solves with the full budget,
so the pose kept is the converged one.  Every re-solve of one drag stays near the pose the drag started
from (the estimator's ``anchor``): what the artist did not drag stays put, and a drag in many moves ends
where one re-solve of the final clicks would.

Throttling: Blender keeps only the newest of the mouse moves queued while a
re-solve runs (the older ones become ``INBETWEEN_MOUSEMOVE``, which the modal
ignores), so a slow re-solve skips moves instead of lagging behind them; moves
of less than :data:`MIN_MOVE_PX` are not re-solved until the release.
"""

from __future__ import annotations

import statistics
import time

from ..estimator.step4_minimise import LIVE_ITER
from . import props, rig, state

#: Photo pixels the landmark must move from where the rig was last solved before it is solved again.
MIN_MOVE_PX = 0.5

#: A re-solve is refused when its RMS exceeds max(RMS_FACTOR x, RMS_JUMP_PX +) the starting pose's.
RMS_FACTOR = 2.0
RMS_JUMP_PX = 5.0


def repose(context, settings, hyp):
    """Pose the existing rig as ``hyp`` and refit the Anthropose camera to it; nothing created or resized."""
    obj = settings.rig
    rig.pose_rig(obj, hyp, settings.stature)
    cam = settings.camera
    if cam is not None and cam.type == "CAMERA" and cam.name in context.scene.objects:
        W, H = state.image_size(settings)
        rig.camera_for_estimate(hyp, W, H, settings.stature, camera=cam, rig=obj)


class LiveDrag:
    """One drag of one landmark with an estimate on the rig (operator state: plain attributes)."""

    def __init__(self, settings, site, hyp, max_hypotheses):
        lm = props.landmark(settings, site)
        self.site = site
        self.max_hypotheses = max_hypotheses
        self.hyp = hyp                      # the last good pose: the next warm start
        self.start = hyp                    # the pose before the drag: every re-solve stays near it
        self.est = None                     # the estimate of the last good re-solve (None: none yet)
        rms0 = float(hyp.get("rms_px", 0.0))
        self.rms_limit = max(RMS_FACTOR * rms0, rms0 + RMS_JUMP_PX)
        self.solved_at = (lm.x, lm.y)       # where the landmark was at the last re-solve
        self.refused = None                 # why the last re-solve was refused (None: the rig is on the landmark)
        self.update_ms = []                 # estimate + re-pose, per accepted re-solve
        self.previous = (settings.estimate_json, settings.hypothesis_index)

    @classmethod
    def begin(cls, context, settings, site, max_hypotheses=8):
        """A LiveDrag when there is a rig to follow (an estimate applied to a usable armature), else None."""
        if settings.running:
            return None
        hyp = state.current_hypothesis(settings)
        if hyp is None or not state.rig_usable(context, settings.rig) or props.landmark(settings, site) is None:
            return None
        return cls(settings, site, hyp, max_hypotheses)

    def follow(self, context, settings, force=False, live=True) -> bool:
        """Re-solve for the landmark's present place and re-pose; False when skipped or refused.
        ``live``: a mouse move's few iterations (:data:`LIVE_ITER`); False: the full re-solve."""
        lm = props.landmark(settings, self.site)
        if not force and max(abs(lm.x - self.solved_at[0]), abs(lm.y - self.solved_at[1])) < MIN_MOVE_PX:
            return False
        self.solved_at = (lm.x, lm.y)
        t0 = time.perf_counter()
        try:
            est = state.run_estimator(state.observation_from_settings(settings), self.max_hypotheses,
                                      warm_start=self.hyp, warm_iter=LIVE_ITER if live else None,
                                      anchor=self.start)
            h = est["hypotheses"][0]
            rms = float(h["rms_px"])
            if not rms <= self.rms_limit:
                self.refused = (f"the rig cannot follow {self.site} here (the fit would miss the clicks by "
                                f"{rms:.0f} px): it keeps its last good pose")
                return False
            repose(context, settings, h)
        except state.UserError as e:
            self.refused = f"the rig cannot follow {self.site} here ({e}): it keeps its last good pose"
            return False
        except Exception as e:  # a rig the artist changed under us: a message, never a traceback in the modal
            self.refused = f"the rig cannot follow ({type(e).__name__}: {e}): it keeps its last good pose"
            return False
        self.hyp, self.est, self.refused = h, est, None
        if live:  # the release's full re-solve is not a live update
            self.update_ms.append(1000.0 * (time.perf_counter() - t0))
        return True

    def finish(self, context, settings):
        """The release: the full re-solve at the final place, from the last live pose; the estimate to keep
        (the last good one if that is refused), or None when the rig never followed."""
        lm = props.landmark(settings, self.site)
        if self.update_ms or (lm.x, lm.y) != self.solved_at:
            self.follow(context, settings, force=True, live=False)
        return self.est

    def status(self) -> str:
        if self.refused:
            return self.refused
        if not self.update_ms:
            return f"dragging {self.site}: the rig follows"
        return (f"dragging {self.site}: the rig follows (RMS {float(self.hyp['rms_px']):.1f} px, "
                f"{self.update_ms[-1]:.0f} ms)")

    def summary(self) -> str:
        if not self.update_ms:
            return f"{self.site} moved; the rig did not follow"
        return (f"{self.site}: {len(self.update_ms)} live updates, median "
                f"{statistics.median(self.update_ms):.0f} ms")

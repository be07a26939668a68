"""The perception wrapper between the env and an agent: frame (+ truth) -> lanes and pose.

Pose sources:

* ``gt`` — the simulator's true camera pose (what offline benchmarks hand to detectors);
* ``fixed`` — the static mount calibration (height and pitch at rest): a conventionally
  calibrated system that ignores pitch dynamics;
* ``predicted`` — the detector's own per-frame estimate;
* ``tracked`` — that estimate smoothed over time by :class:`perception.tracker.PoseTracker`
  (a Kalman filter driven by the commanded acceleration, gating outliers).
"""
from __future__ import annotations



from .detector import check_pose_source, run_detector, traits
from .types import Detection, Detector, FrameInput, GroundTruth, Pose

POSE_SOURCES = ("gt", "fixed", "predicted", "tracked")


def truth_from_info(info: dict) -> GroundTruth:
    return GroundTruth.from_info(info)


class PerceptionPipeline:
    """Runs ``detector`` with a pose source; :meth:`__call__` takes the env's (obs, info)."""

    def __init__(self, detector: Detector, pose_source: str = "gt", mount: Pose | None = None, tracker=None):
        if pose_source not in POSE_SOURCES:
            raise ValueError(f"pose source must be one of {', '.join(POSE_SOURCES)}, got {pose_source!r}")
        self.detector, self.pose_source, self.mount = detector, pose_source, mount
        check_pose_source(detector, pose_source)
        self.reads_truth = traits(detector).reads_truth
        if pose_source == "tracked" and tracker is None:
            from .tracker import PoseTracker  # filterpy is a dependency: a missing one is an error

            tracker = PoseTracker()
        self.tracker = tracker
        self.frame_index = 0

    def reset(self) -> None:
        self.detector.reset()
        if self.tracker is not None:
            self.tracker.reset()
        self.frame_index = 0

    def __call__(self, obs: dict, info: dict) -> Detection:
        if self.frame_index == 0 and self.tracker is not None and "mount_height" in info:
            self.tracker.set_mount(info["mount_height"], info["mount_pitch"])
        truth = truth_from_info(info)
        # only a detector that declares it (reads_truth = True, the oracles) is handed the truth
        frame = FrameInput(obs["image"], truth if self.reads_truth else None, self.frame_index)
        self.frame_index += 1
        src = self.pose_source
        if src == "gt":
            return run_detector(self.detector, frame, truth.pose)
        if src == "fixed":
            mount = self.mount or Pose(info["mount_height"], info["mount_pitch"])
            return run_detector(self.detector, frame, mount)
        if src == "predicted" or self.tracker is None:
            return run_detector(self.detector, frame, None)
        # tracked: estimate, filter, then detect with the filtered pose
        try:
            est = self.detector.estimate_pose(frame)
        except Exception as e:  # recorded like any detector failure; the tracker coasts
            est, err = None, f"{type(e).__name__}: {e}"
        else:
            err = None if isinstance(est, Pose) and est.is_finite() else f"non-finite pose {est!r}"
        pose = self.tracker.update(est if err is None else None, info.get("accel", 0.0), info.get("t"))
        det = run_detector(self.detector, frame, pose)
        det.estimated_pose = est if err is None else None
        if err and not det.error:
            det.error = err
        return det

"""The perception wrapper between the env and an agent: frame (+ truth) -> lanes and pose.

Pose sources:

* ``gt`` — the simulator's true camera pose (what offline benchmarks hand to detectors);
* ``fixed`` — the static calibration the car believes (the scenario's ``camera.calibration_*``,
  by default the true mount at rest): a conventionally calibrated system that ignores pitch
  dynamics, and that a loaded boot, a shifted or drifting mount make wrong;
* ``predicted`` — the detector's own per-frame estimate;
* ``tracked`` — that estimate smoothed over time by :class:`perception.tracker.PoseTracker`
  (a vision-only Kalman filter driven by the achieved acceleration, gating outliers);
* ``tracked-imu`` — that estimate fused with the car's gyro by
  :class:`perception.imu_tracker.ImuPoseTracker` (the body pitch from the gyro, the road's pitch
  under the car and the gyro's bias as states of their own, a suspension that settles to the
  fitted dive within a fraction of a second of the same acceleration, the detector's noise fitted
  or estimated online);
* ``tracked-rh`` — that estimate fused with the car's ride-height sensors (headlamp levelling) by
  :class:`perception.ride_height_tracker.RideHeightPoseTracker`: the levelling's pose frame by
  frame, plus the camera's offset from it (a shifted mount, a wrong calibration) learnt from the
  detector's estimates.

``lanes``: ``"raw"`` hands the detector's lanes on as they are; ``"tracked"`` passes them through
:class:`perception.lane_tracker.LaneTracker` (lines tracked over frames on one filtered road
model, confirmed before use, coasting through misses), whose road model the agents then use.

``latency_frames`` delays whichever pose the source gives by that many frames (the scenario's
``faults.pose_latency_frames``): the lanes of frame n are detected with the pose of frame n - k.
"""
from __future__ import annotations

from collections import deque

from .detector import check_pose, check_pose_source, run_detector, start_episode, traits
from .types import LANE_MODES, Detection, Detector, FrameInput, GroundTruth, Pose

POSE_SOURCES = ("gt", "fixed", "predicted", "tracked", "tracked-imu", "tracked-rh")


def truth_from_info(info: dict) -> GroundTruth:
    return GroundTruth.from_info(info)


class PerceptionPipeline:
    """Runs ``detector`` with a pose source; :meth:`__call__` takes the env's (obs, info)."""

    def __init__(self, detector: Detector, pose_source: str = "gt", mount: Pose | None = None, tracker=None,
                 latency_frames: int = 0, lanes: str = "raw"):
        if lanes not in LANE_MODES:
            raise ValueError(f"lanes must be one of {', '.join(LANE_MODES)}, got {lanes!r}")
        if lanes == "tracked":
            from .lane_tracker import LaneTracker

            self.lane_tracker = LaneTracker()
        else:
            self.lane_tracker = None
        if pose_source not in POSE_SOURCES:
            raise ValueError(f"pose source must be one of {', '.join(POSE_SOURCES)}, got {pose_source!r}")
        self.detector, self.pose_source, self.mount = detector, pose_source, mount
        check_pose_source(detector, pose_source)
        self.reads_truth = traits(detector).reads_truth
        if pose_source == "tracked" and tracker is None:
            from .tracker import PoseTracker, params_for  # filterpy is a dependency: a missing one is an error

            tracker = PoseTracker(params_for(detector))
        if pose_source == "tracked-imu" and tracker is None:
            from .imu_tracker import ImuPoseTracker, fitted_error
            from .tracker import matching_params

            noise, slow = fitted_error(matching_params(detector))  # one lookup: it hashes the weights
            tracker = ImuPoseTracker(fitted_noise=noise, slow_error=slow)
        if pose_source == "tracked-rh" and tracker is None:
            from .imu_tracker import fitted_noise
            from .ride_height_tracker import RideHeightPoseTracker

            tracker = RideHeightPoseTracker(fitted_noise=fitted_noise(detector))
        self.tracker = tracker
        if latency_frames < 0:
            raise ValueError(f"latency_frames must be >= 0, got {latency_frames}")
        self.latency = int(latency_frames)
        self._poses: deque = deque(maxlen=self.latency + 1)
        self.frame_index = 0
        self._t = None
        self._lane_t = None

    def reset(self, seed: int | None = None) -> None:
        """Before an episode; ``seed`` (the episode's) reaches a detector that draws its own errors
        per episode (``seed_episode(seed)``, e.g. oracle-2d's pose noise)."""
        start_episode(self.detector, seed)
        if self.tracker is not None:
            self.tracker.reset()
        if self.lane_tracker is not None:
            self.lane_tracker.reset(seed)
        self._poses.clear()
        self.frame_index = 0
        self._t = None
        self._lane_t = None

    def __call__(self, obs: dict, info: dict) -> Detection:
        det = self._detect(obs, info)
        if self.lane_tracker is None:
            return det
        t = info.get("t", 0.0)
        dt = t - self._lane_t if self._lane_t is not None and t > self._lane_t else 0.05
        self._lane_t = t
        return self.lane_tracker(det, info, dt)

    def _late(self, pose: Pose | None) -> Pose | None:
        """The pose of ``latency`` frames ago (the oldest there is at the start of an episode)."""
        if not self.latency:
            return pose
        self._poses.append(pose)
        return self._poses[0]

    def _detect(self, obs: dict, info: dict) -> Detection:
        if self.frame_index == 0 and self.tracker is not None and "mount_height" in info:
            self.tracker.set_mount(*self._calibration(info))
        truth = truth_from_info(info)
        # only a detector that declares it (reads_truth = True, the oracles) is handed the truth
        frame = FrameInput(obs["image"], truth if self.reads_truth else None, self.frame_index)
        self.frame_index += 1
        src = self.pose_source
        if src == "gt":
            return run_detector(self.detector, frame, self._late(truth.pose))
        if src == "fixed":
            return run_detector(self.detector, frame, self.mount or Pose(*self._calibration(info)))
        if src == "predicted" or self.tracker is None:
            if self.latency:
                return self._predicted_late(frame)
            return run_detector(self.detector, frame, None)
        # tracked: estimate, filter, then detect with the filtered pose (a failed estimate: it coasts)
        est, err = self._estimate(frame)
        if src in ("tracked-imu", "tracked-rh"):
            t = info.get("t", 0.0)
            dt = t - self._t if self._t is not None and t > self._t else 0.05
            self._t = t
            if src == "tracked-imu":
                pose = self.tracker.update(est if err is None else None, info.get("imu"), dt, info.get("accel", 0.0),
                                           info.get("speed"))
            else:
                pose = self.tracker.update(est if err is None else None, info.get("ride_height"), dt)
        else:
            pose = self.tracker.update(est if err is None else None, info.get("accel", 0.0), info.get("t"))
        det = run_detector(self.detector, frame, self._late(pose))
        det.estimated_pose = est if err is None else None
        if err and not det.error:
            det.error = err
        return det

    @staticmethod
    def _calibration(info: dict) -> tuple[float, float]:
        """The (height, pitch) the car believes: the scenario's calibration, else the mount."""
        return (info.get("calibration_height", info["mount_height"]),
                info.get("calibration_pitch", info["mount_pitch"]))

    def _estimate(self, frame: FrameInput) -> tuple[Pose | None, str | None]:
        """The detector's pose estimate of ``frame``, or the error that it raised or returned."""
        try:
            return check_pose(self.detector.estimate_pose(frame)), None
        except SystemExit as e:  # recorded like any detector failure
            return None, f"exit({e.code!r})"
        except Exception as e:
            return None, f"{type(e).__name__}: {e}"

    def _predicted_late(self, frame: FrameInput) -> Detection:
        """``predicted`` with latency: estimate on this frame, detect with the estimate of k frames ago."""
        est, err = self._estimate(frame)
        if err:
            return Detection([], None, None, error=err)
        det = run_detector(self.detector, frame, self._late(est))
        det.estimated_pose = est
        return det

"""An episode file is reused only when nothing that can change its result has changed: the two
holes of the first contract (an edited plug-in, a wrapped detector's weights) stay closed."""
import importlib
import sys
import textwrap

from evaluation import detectors
from evaluation.jobs import build_jobs, job_config
from run_eval import parse_args

PLUGIN = """
from perception.types import DetectorBase, Lane3D

class BiasedOracle(DetectorBase):
    name = "biased"
    estimates_pose = True
    reads_truth = True
    def estimate_pose(self, frame):
        return frame.truth.pose
    def detect(self, frame, pose):
        return [Lane3D(l, 1.0) for l in frame.truth.lanes]
    BIAS_DEG = {bias}
"""


def _fingerprint(argv):
    detectors._DETECTORS.clear()
    (job,) = build_jobs(parse_args(["--scenarios", "flat_straight", "--pose", "gt", *argv]))
    return job.fingerprint, job_config(job)


def test_an_edited_plugin_module_gets_new_episodes(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    src = tmp_path / "my_biased_plugin.py"
    src.write_text(textwrap.dedent(PLUGIN.format(bias=1.0)))
    first, config = _fingerprint(["--detector", "my_biased_plugin:BiasedOracle"])
    assert any(f.endswith("my_biased_plugin.py") for f in config["detector_files_sha256"])
    src.write_text(textwrap.dedent(PLUGIN.format(bias=3.0)))
    sys.modules.pop("my_biased_plugin", None)
    importlib.invalidate_caches()
    second, _ = _fingerprint(["--detector", "my_biased_plugin:BiasedOracle"])
    assert first != second
    assert _fingerprint(["--detector", "my_biased_plugin:BiasedOracle"])[0] == second  # and stable


def test_a_wrapped_detectors_weights_are_fingerprinted():
    _, config = _fingerprint(["--detector", "ipm-classic", "--detector-arg", "pose_estimator=clgo"])
    files = config["detector_files_sha256"]
    assert any(f.endswith("clgo.pt") for f in files), files  # CLGo's weights, read through the wrapper
    assert any(f.endswith("ipm_classic.py") for f in files) and all(v != "missing" for v in files.values())
    _, alone = _fingerprint(["--detector", "ipm-classic"])
    assert not any(f.endswith("clgo.pt") for f in alone["detector_files_sha256"])

"""run_eval.py --backend ray on a local, token-authenticated Ray (2 CPUs, ``RAY_AUTH_MODE=token``
where the installed Ray knows it: 2.52 and later): the same results as a serial run, byte for byte;
a failing episode is recorded and the run goes on; the offline benchmark splits frames across
tasks with the same metrics. Skipped where Ray is not installed (the ``ray`` extra; ``make test``
installs it)."""
import json
import os
import shutil
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[ray]')")

import run_eval  # noqa: E402
from agents.pure_pursuit import PurePursuitAgent  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


class Exploding(PurePursuitAgent):
    """Fails on hard_accel_brake, every time (so its retry fails too)."""

    def act(self, detection, obs, info=None):
        if self.scenario is not None and self.scenario.name == "hard_accel_brake":
            raise RuntimeError("actuator fault")
        return super().act(detection, obs, info)


def _token_auth_known() -> bool:
    major, minor = (int(x) for x in ray.__version__.split(".")[:2])
    return (major, minor) >= (2, 52)


@pytest.fixture(scope="module")
def local_ray():
    old = os.environ.get("RAY_AUTH_MODE")
    if _token_auth_known():
        os.environ["RAY_AUTH_MODE"] = "token"  # ray.init generates the token of a local cluster itself
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             runtime_env={"env_vars": {"PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}})
    yield
    ray.shutdown()
    if old is None:
        os.environ.pop("RAY_AUTH_MODE", None)
    else:
        os.environ["RAY_AUTH_MODE"] = old


def test_ray_backend_writes_what_a_serial_run_writes(local_ray, tmp_path):
    out = tmp_path / "out"
    argv = ["--scenarios", "flat_straight", "speed_bumps", "--detector", "oracle", "--pose", "gt", "predicted",
            "--detector-arg", "pose_noise_pitch_deg=0.3", "--max-steps", "25", "--seeds", "2", "--out", str(out)]
    assert run_eval.main(argv + ["--workers", "1"]) == 0
    serial = tmp_path / "serial"
    shutil.move(out, serial)
    assert run_eval.main(argv + ["--backend", "ray"]) == 0
    for name in ("results.json", "results.csv", "scorecard.json"):
        assert (out / name).read_bytes() == (serial / name).read_bytes(), name
    eps = sorted(p.name for p in (out / "episodes").glob("*.json"))
    assert len(eps) == 8 and eps == sorted(p.name for p in (serial / "episodes").glob("*.json"))
    for e in eps:
        assert (out / "episodes" / e).read_bytes() == (serial / "episodes" / e).read_bytes()
    # resume across backends: everything is on disk, nothing runs again
    (out / "results.json").unlink()
    assert run_eval.main(argv + ["--workers", "1"]) == 0
    assert (out / "results.json").read_bytes() == (serial / "results.json").read_bytes()


def test_a_failing_episode_is_recorded_and_the_run_goes_on(local_ray, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["--scenarios", "flat_straight", "hard_accel_brake", "--detector", "oracle", "--pose", "gt",
            "--agent", "tests.test_ray:Exploding", "--max-steps", "10", "--out", str(out)]
    for backend in (["--backend", "ray"], ["--workers", "1"]):
        assert run_eval.main(argv + backend) == 0
        err = capsys.readouterr().err
        assert "1 of 2 episodes failed" in err and "actuator fault" in err
        doc = json.loads((out / "results.json").read_text())
        assert [r["scenario"] for r in doc["summary"]] == ["flat_straight"]
        assert doc["failed"][0]["scenario"] == "hard_accel_brake" and "actuator fault" in doc["failed"][0]["error"]
        assert len(list((out / "episodes").glob("*.json"))) == 1  # the failed one is retried by a rerun


def test_benchmark_on_ray_gives_the_serial_metrics(local_ray):
    from perception import benchmark

    serial = benchmark.run("oracle", "balanced", 6, ("gt", "fixed"))
    on_ray = benchmark.run("oracle", "balanced", 6, ("gt", "fixed"), backend="ray")
    assert on_ray["results"] == serial["results"]

"""Installed as a package, the tool is whole: the wheel holds the commands, the weights, the
scenarios and every data file the code reads, and its main job runs from another directory."""
import json
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    # built from a copy: setuptools writes build/ and *.egg-info beside the sources it builds
    src = tmp_path_factory.mktemp("src") / "clgo-env"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", "runs", "results", "build", "data",
                                                             "*.egg-info", "__pycache__", ".pytest_cache"))
    try:
        subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out),
                        str(src)], check=True, capture_output=True, text=True, timeout=600)
    except subprocess.CalledProcessError as e:
        pytest.fail(f"pip wheel failed: {e.stderr[-2000:]}")
    (whl,) = out.glob("clgo_env-*.whl")
    return whl


def test_the_wheel_holds_the_commands_and_every_data_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ("run_eval.py", "perception/tracker_params.json", "perception/clgo/weights/clgo.pt",
              "scenarios/flat_straight.toml", "scenarios/hard/brake_into_curve.toml",
              "evaluation/templates/index.html.j2", "evaluation/references/default.json",
              "evaluation/references/hard.json", "evaluation/references/headroom.json"):
        assert f in names, f
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    scripts = zipfile.ZipFile(wheel).read(entry).decode()
    for cmd in ("clgo-eval = run_eval:main", "clgo-benchmark", "clgo-evaluate", "clgo-report", "clgo-ab",
                "clgo-tracker-fit", "clgo-train", "clgo-reference = evaluation.reference:main", "clgo-tracker-replay"):
        assert cmd in scripts, cmd


def test_the_installed_package_runs_an_episode_from_another_directory(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    # the dependencies (torch and the rest) come from this environment, not a new download; the
    # project itself only from the wheel (a plain path line: this environment's editable hook of
    # the checkout is not activated)
    site = Path(subprocess.check_output([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                        text=True).strip())
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel)], check=True,
                   timeout=300, capture_output=True)
    run = tmp_path / "elsewhere"
    run.mkdir()
    where = subprocess.check_output([str(py), "-c", "import clgo_env, perception.tracker as t; "
                                     "print(clgo_env.__file__); print(t.PARAMS_FILE.is_file())"], cwd=run, text=True)
    assert str(ROOT) not in where.splitlines()[0] and where.splitlines()[1] == "True"
    res = subprocess.run([str(venv / "bin" / "clgo-eval"), "--scenarios", "flat_straight", "--detector", "oracle",
                          "--pose", "gt", "tracked", "--max-steps", "5", "--out", "out"], cwd=run, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    doc = json.loads((run / "out" / "results.json").read_text())
    assert len(doc["episodes"]) == 2 and not doc.get("failed")
    # the shipped references come with the package: an installed user can tell whether their machine
    # reproduces them (here a run that is not the default suite: every reference row is missing, exit 1)
    res = subprocess.run([str(venv / "bin" / "clgo-reference"), "out",
                          subprocess.check_output([str(py), "-c", "from evaluation.reference import REFERENCE_DIR as d; "
                                                   "print(d / 'default.json')"], cwd=run, text=True).strip()],
                         cwd=run, capture_output=True, text=True, timeout=120)
    assert res.returncode == 1 and "rows agree with the reference" in res.stdout, res.stdout + res.stderr

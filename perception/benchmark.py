"""Offline detector benchmark on a deterministic test split, per pose source (the paper's Table 1).

    python -m perception.benchmark --detector NAME --split balanced|rare|visual [--frames N]
                                   [--pose gt,predicted,fixed] [--seed 0] [--out DIR] [--json OUT]
                                   [--data APOLLO_DIR] [--predictions PRED.json]
                                   [--detector-arg key=value ...] [--lane-width-m W[,W...]]

Renders test frames ``0..N-1`` of the split (or reads ``--data``, an Apollo-layout directory),
runs the detector with each pose source — ``gt`` (the frame's true pose), ``fixed`` (the nominal
mount calibration, 1.6 m and 5 deg, the middle of Apollo's ranges), ``predicted`` (the detector's
own estimate) — writes the ground truth and one Apollo-format prediction file per source under
``--out``, and prints Height [cm], Pitch [deg] (mean absolute errors), H bias [cm], P bias [deg]
(their signed means, estimate minus truth), F-Score, AP [%], X/Z error near/far [m], and what one
frame tells of the closed loop (the agents' ego-centre error at 8 m [m], the ego lane's width as
they read it there minus the true one [m], and the share of frames with a ghost line in the ego
corridor [%], docs/metric.md) per source plus the "decrease" row
(predicted - gt). ``--predictions`` scores a file made elsewhere instead. ``--breakdown`` adds,
per source, what became of each true line and prediction at the best threshold (docs/metric.md,
"What a split's F loses"). ``--lane-width-m W`` renders the same roads with every lane W wide:
how a detector's lines and pose follow a width its training may not have shown it (the common
splits' lanes are 3.6 +- 0.08 m; docs/training.md, round 30); several widths, comma-separated,
run one after the other and end with a sweep table (per width and source: F, X near, the centre's
and the ego lane's width error at 8 m as the agents read them, the pose's signed errors).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .cli import InputError, check_output_file, input_errors
from .detector import FrameInput, GroundTruth, Pose, check_pose_source, create, run_detector, traits
from .io import atomic_write_text
from .metrics import evaluate_records, fmt, read_records_any
from .plugins import parse_kwargs

FIXED_POSE = Pose(1.6, math.radians(5.0))
SOURCES = ("gt", "fixed", "predicted")
COLUMNS = [("Height", "height_cm"), ("Pitch", "pitch_deg"), ("H bias", "height_bias_cm"), ("P bias", "pitch_bias_deg"),
           ("F-Score", "f_score"), ("AP", "ap"),
           ("X near", "x_error_near"), ("X far", "x_error_far"), ("Z near", "z_error_near"), ("Z far", "z_error_far"),
           ("Ctr 8m", "centre_err_8m"), ("Width 8m", "width_err_8m"), ("Bend out", "bend_outward_8m"),
           ("Ghost %", "ghost_pct")]


def frame_count(split: str, frames: int, data: Path | None = None) -> int:
    if data:
        from clgo_env.dataset import ApolloDataset

        n = len(ApolloDataset(data, split, "test"))
        return min(frames, n) if frames else n
    return frames


def load_frames(split: str, frames: int, seed: int = 0, data: Path | None = None, start: int = 0,
                lane_width_m: float | None = None):
    """Yields the test split's frames ``start .. frames - 1`` (with their ``raw_file``); rendered
    with every lane ``lane_width_m`` wide if given (the same roads otherwise)."""
    if data:
        from clgo_env.dataset import ApolloDataset

        ds = ApolloDataset(data, split, "test")
        for i in range(start, min(frames, len(ds)) if frames else len(ds)):
            yield ds[i]
        return
    from clgo_env.dataset import check_split, render_sample

    check_split(split)
    for i in range(start, frames):
        f = render_sample(split, "test", seed, i, lane_width_m=lane_width_m)
        f.raw_file = f"images/{split}_test/{i:06d}.jpg"
        yield f


CENTRE_Y_STEP_M = 2.0
LANE_WIDTH_RANGE_M = (2.5, 5.0)  # neighbouring lines this far apart bound a lane


def centre_lines(lanes) -> tuple[list[np.ndarray], list[float]]:
    """Centre lines estimated from detected lane lines: the midline of each pair of neighbouring
    lines (ordered by X where both exist) that lie a plausible lane width apart, over the Y range
    they share; probability the smaller of the two. So that the files we write carry
    ``centerLines`` as the Apollo format (and the reference evaluator) expect."""
    lines = []
    for lane in lanes:
        p = np.asarray(lane.points, float)
        p = p[np.argsort(p[:, 1], kind="mergesort")]
        lines.append((p, float(lane.prob)))
    out, probs = [], []
    for (a, pa), (b, pb) in _neighbours(lines):
        y0, y1 = max(a[0, 1], b[0, 1]), min(a[-1, 1], b[-1, 1])
        if y1 - y0 < 2 * CENTRE_Y_STEP_M:
            continue
        y = np.arange(y0, y1 + 1e-9, CENTRE_Y_STEP_M)
        xa, xb = np.interp(y, a[:, 1], a[:, 0]), np.interp(y, b[:, 1], b[:, 0])
        if not LANE_WIDTH_RANGE_M[0] <= float(np.median(xb - xa)) <= LANE_WIDTH_RANGE_M[1]:
            continue
        z = 0.5 * (np.interp(y, a[:, 1], a[:, 2]) + np.interp(y, b[:, 1], b[:, 2]))
        out.append(np.stack([0.5 * (xa + xb), y, z], -1))
        probs.append(min(pa, pb))
    return out, probs


def _neighbours(lines):
    def x_ref(p):
        return float(np.interp(np.clip(10.0, p[0, 1], p[-1, 1]), p[:, 1], p[:, 0]))

    ordered = sorted(lines, key=lambda t: x_ref(t[0]))
    return list(zip(ordered[:-1], ordered[1:]))


def prediction_record(raw_file: str, det) -> dict:
    centres, centre_probs = centre_lines(det.lanes)
    rec = {"raw_file": raw_file, "laneLines": [np.round(l.points, 4).tolist() for l in det.lanes],
           "laneLines_prob": [float(l.prob) for l in det.lanes],
           "centerLines": [np.round(c, 4).tolist() for c in centres], "centerLines_prob": centre_probs}
    if det.pose is not None:
        rec["cam_height"], rec["cam_pitch"] = float(det.pose.height_m), float(det.pose.pitch_rad)
    if det.error:
        rec["error"] = det.error
    return rec


def agent_view(gt_records: list[dict], pred_records: list[dict]) -> dict:
    """What one frame can tell of the closed loop (docs/metric.md): the mean |error| [m] at 8 m of
    the ego centre the agents take from the lanes of p >= 0.5 against the true one (the centre
    line nearest the camera), the ego lane's width as they read it at 8 m minus the true one [m]
    (frames where both of its lines are seen), and the share of frames [%] with a ghost line in the
    ego corridor (:func:`perception.centreline.count_ghosts`)."""
    from .centreline import count_ghosts, ego_centreline, x_along

    errs, outward, ghosts, widths = [], [], [], []
    for g, p in zip(gt_records, pred_records):
        centres = [np.asarray(c, float) for c in g.get("centerLines", []) if len(c) >= 2]
        if not centres:
            continue
        at8 = [abs(float(x_along(c, 8.0))) for c in centres]
        if not np.isfinite(at8).any():
            continue
        centre = centres[int(np.nanargmin(at8))]
        true_lines = [np.asarray(l, float) for l in g["laneLines"] if len(l) >= 2]
        xs = sorted(float(x_along(l, 8.0)) for l in true_lines)
        xs = [x for x in xs if np.isfinite(x)]
        c8 = float(x_along(centre, 8.0))
        left, right = [x for x in xs if x < c8], [x for x in xs if x > c8]
        width = right[0] - left[-1] if left and right else 3.6
        lines = [np.asarray(l, float) for l, pr in zip(p.get("laneLines", []), p.get("laneLines_prob", []))
                 if pr >= 0.5 and len(l) >= 2]
        c = ego_centreline(lines, width) if lines else None
        e = c.x_at(8.0) - c8 if c is not None else math.nan
        if c is not None and c.both and left and right:
            widths.append(c.width - width)
        if np.isfinite(e):
            errs.append(abs(e))
            bend = _bend_sign(centre)
            if bend:
                outward.append(e * bend)
        ghosts.append(count_ghosts(lines, true_lines, centre, width) > 0)
    return {"centre_err_8m": float(np.mean(errs)) if errs else math.nan,
            "bend_outward_8m": float(np.mean(outward)) if outward else math.nan,
            "ghost_pct": 100.0 * float(np.mean(ghosts)) if ghosts else math.nan,
            "width_err_8m": float(np.mean(widths)) if widths else math.nan}


def _bend_sign(centre: np.ndarray) -> float:
    """+1 where the true centre bends left over 5-30 m (more than ``BEND_CURVATURE``), -1 right, 0
    otherwise: the sign that turns a centre error (X right) into one towards the bend's outside."""
    from .centreline import BEND_CURVATURE, x_along

    y = np.arange(5.0, 30.1, 2.5)
    x = np.array([float(x_along(centre, v)) for v in y])
    if not np.isfinite(x).all():
        return 0.0
    kappa = -2.0 * np.polyfit(y, x, 2)[0]  # x'' < 0: bending left (X right), the road's curvature > 0
    return float(np.sign(kappa)) if abs(kappa) > BEND_CURVATURE else 0.0


def figures(result: dict) -> dict:
    r, p = result["laneLines"], result["pose"]
    return {"height_cm": p["height_error_m"] * 100, "pitch_deg": p["pitch_error_deg"],
            "height_bias_cm": p["height_bias_m"] * 100, "pitch_bias_deg": p["pitch_bias_deg"],
            **{k: r[k] * (100 if k in ("f_score", "ap") else 1) for k in
               ("f_score", "ap", "x_error_near", "x_error_far", "z_error_near", "z_error_far")},
            "recall": r["recall"] * 100, "precision": r["precision"] * 100,
            **({"breakdown": r["breakdown"]} if "breakdown" in r else {})}


def detect(det, frames, sources, total: int | None = None, split: str = "") -> tuple[list, dict, dict]:
    """Ground-truth records, prediction records per pose source, and error counts, frame by frame
    (``det`` None: ground truth only)."""
    gt_records, preds, errors = [], {s: [] for s in sources}, {s: 0 for s in sources}
    reads_truth = det is not None and traits(det).reads_truth
    if det is not None:
        det.reset()  # once: frames are independent scenes; a per-frame reset would repeat noise draws
    for f in tqdm(frames, total=total, desc=f"benchmark {split}", disable=total is None):
        gt_records.append(f.record())
        if det is None:
            continue
        truth = GroundTruth.from_frame(f)
        for s in sources:
            pose = {"gt": truth.pose, "fixed": FIXED_POSE, "predicted": None}[s]
            d = run_detector(det, FrameInput(f.image, truth if reads_truth else None), pose)
            errors[s] += d.error is not None
            preds[s].append(prediction_record(f.raw_file, d))
    return gt_records, preds, errors


def _chunk(detector, detector_args, split, seed, data, sources, start, stop, threads, lane_width_m=None):
    import torch

    torch.set_num_threads(threads)
    return detect(create(detector, **detector_args), load_frames(split, stop, seed, data, start, lane_width_m),
                  sources)


def _detect_on_ray(detector, detector_args, split, n, seed, data, sources, chunk: int = 0, cpus_per_task: int = 1,
                   lane_width_m: float | None = None):
    """:func:`detect` over chunks of frames, one Ray task each, concatenated in frame order. The
    metrics equal a serial run's for any detector whose output depends only on the frame (CLGo,
    ipm-classic, the noise-free oracle); a detector with its own random state draws per chunk."""
    from .parallel import start_ray

    ray = start_ray()
    size = chunk or max(1, -(-n // max(1, 2 * int(ray.available_resources().get("CPU", 1)))))
    task = ray.remote(num_cpus=cpus_per_task, max_retries=1, retry_exceptions=True)(_chunk)
    refs = [task.remote(detector, detector_args, split, seed, data, sources, a, min(n, a + size), cpus_per_task,
                        lane_width_m)
            for a in range(0, n, size)]
    gt_records, preds, errors = [], {s: [] for s in sources}, {s: 0 for s in sources}
    for g, p, e in tqdm((ray.get(r) for r in refs), total=len(refs), desc=f"benchmark {split} (ray)"):
        gt_records += g
        for s in sources:
            preds[s] += p[s]
            errors[s] += e[s]
    return gt_records, preds, errors


def check_lane_width(lane_width_m: float, data: Path | None = None) -> None:
    """Refuses a ``--lane-width-m`` outside a road's bounds, or beside ``--data``."""
    from clgo_env.road import RoadConfig
    from clgo_env.spec import spec

    if data is not None:
        raise ValueError("--lane-width-m renders the split's roads at that width; it cannot apply to --data")
    bounds = spec(RoadConfig, "lane_width_m")
    if not bounds.lo <= lane_width_m <= bounds.hi:
        raise ValueError(f"--lane-width-m must be within [{bounds.lo}, {bounds.hi}] m (a road's bounds), got {lane_width_m}")


def run(detector: str, split: str, frames: int, sources=("gt", "predicted"), seed: int = 0, out: Path | None = None,
        data: Path | None = None, detector_args: dict | None = None, predictions: Path | None = None,
        backend: str = "local", breakdown: bool = False, lane_width_m: float | None = None) -> dict:
    for s in sources:
        if s not in SOURCES:
            raise ValueError(f"--pose: unknown pose source {s!r}; choose from {', '.join(SOURCES)}")
    if data is None:
        from clgo_env.dataset import check_split

        check_split(split)
    if lane_width_m is not None:
        check_lane_width(lane_width_m, data)
    det = None if predictions else create(detector, **(detector_args or {}))
    if det is not None and "predicted" in sources:
        check_pose_source(det, "predicted", detector)
    n = frame_count(split, frames, data)
    if backend == "ray" and det is not None:
        gt_records, preds, errors = _detect_on_ray(detector, detector_args or {}, split, n, seed, data, sources,
                                                   lane_width_m=lane_width_m)
    else:
        gt_records, preds, errors = detect(det, load_frames(split, n, seed, data, lane_width_m=lane_width_m),
                                           sources, n, split)
    results = {}
    if predictions:
        ext = read_records_any(predictions)
        results["external"] = figures(evaluate_records(gt_records, ext, str(predictions), breakdown=breakdown))
        by_file = {r["raw_file"]: r for r in ext}
        results["external"].update(agent_view(gt_records, [by_file.get(g["raw_file"], {}) for g in gt_records]))
    else:
        for s in sources:
            results[s] = figures(evaluate_records(gt_records, preds[s], f"{s} predictions", breakdown=breakdown))
            results[s].update(agent_view(gt_records, preds[s]))
            results[s]["detector_errors"] = errors[s]
        if "gt" in results and "predicted" in results:
            results["decrease"] = {k: results["predicted"][k] - results["gt"][k] for k, _ in
                                   [(c, None) for _, c in COLUMNS]}
    if out:
        out = Path(out)
        atomic_write_text(out / "gt.json", "".join(json.dumps(r) + "\n" for r in gt_records))
        for s, recs in preds.items():
            if recs:
                atomic_write_text(out / f"pred_{s}.json", "".join(json.dumps(r) + "\n" for r in recs))
    return {"detector": detector, "split": split, "frames": len(gt_records), "seed": seed,
            "lane_width_m": lane_width_m, "results": results}


#: columns printed with 2 decimals (scores [%], heights [cm]); the others with 3 (metres, degrees)
TWO_DECIMALS = ("f_score", "ap", "height_cm", "height_bias_cm")


def _cell(fig: dict, key: str) -> str:
    return f"{fmt(fig[key], 1, 2 if key in TWO_DECIMALS else 3):>10}"


def table(summary: dict) -> str:
    width = f"  lane width {summary['lane_width_m']:g} m" if summary.get("lane_width_m") is not None else ""
    lines = [f"detector {summary['detector']}  split {summary['split']}  frames {summary['frames']}{width}",
             f"{'pose':<11}" + "".join(f"{n:>10}" for n, _ in COLUMNS)]
    for src, fig in summary["results"].items():
        lines.append(f"{src:<11}" + "".join(_cell(fig, k) for _, k in COLUMNS))
    return "\n".join(lines)


SWEEP_COLUMNS = [("F-Score", "f_score"), ("X near", "x_error_near"), ("Ctr 8m", "centre_err_8m"),
                 ("Width 8m", "width_err_8m"), ("H bias", "height_bias_cm"), ("P bias", "pitch_bias_deg")]


def sweep_table(summaries: list[dict]) -> str:
    """One row per lane width and pose source: how the lines' placement (the ego lane's width as
    read, against the true one) and the pose's signed error follow the width."""
    first = summaries[0]
    lines = [f"lane width sweep: detector {first['detector']}  split {first['split']}  frames {first['frames']}",
             f"{'width [m]':<10}{'pose':<11}" + "".join(f"{n:>10}" for n, _ in SWEEP_COLUMNS)]
    for summary in summaries:
        for src, fig in summary["results"].items():
            if src == "decrease":
                continue
            lines.append(f"{summary['lane_width_m']:<10.2f}{src:<11}" + "".join(
                _cell(fig, k) for _, k in SWEEP_COLUMNS))
    return "\n".join(lines)


def _widths(text: str) -> list[float]:
    try:
        widths = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected lane widths in metres, comma-separated (e.g. 3.25 or 3.0,3.6), "
                                         f"got {text!r}") from None
    if not widths:
        raise argparse.ArgumentTypeError("expected at least one lane width [m]")
    return widths


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m perception.benchmark", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--detector", default="oracle")
    p.add_argument("--split", default="balanced")
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--pose", default="gt,predicted", help="comma-separated: gt, fixed, predicted")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path)
    p.add_argument("--json", type=Path)
    p.add_argument("--data", type=Path, help="an Apollo-layout directory instead of rendering")
    p.add_argument("--lane-width-m", type=_widths,
                   help="render every road of the split with lanes this wide [m] (3.0-4.0; the same roads, poses "
                        "and looks otherwise): how a detector's lanes and pose follow the width; several, "
                        "comma-separated, run one after the other with a summary table (--out DIR/width_W each)")
    p.add_argument("--predictions", type=Path, help="score this Apollo-format prediction file")
    p.add_argument("--detector-arg", action="append", help="key=value passed to the detector")
    p.add_argument("--backend", default="local", choices=("local", "ray"),
                   help="ray: split the frames across Ray tasks (same metrics for deterministic detectors)")
    p.add_argument("--breakdown", action="store_true",
                   help="per pose source, what became of each true line and prediction (docs/metric.md)")
    p.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    a = p.parse_args(argv)
    if a.frames < 1:
        p.error(f"--frames must be >= 1, got {a.frames}")
    widths = a.lane_width_m or [None]
    sweep = len(widths) > 1
    summaries = []
    try:
        with input_errors(a.debug):
            check_output_file(a.json)
            if sweep and a.predictions:
                raise ValueError("--predictions scores one file; a lane-width sweep (several --lane-width-m) runs "
                                 "the detector at each width: give one width")
            for w in widths:  # every width checked before the first is run
                if w is not None:
                    check_lane_width(w, a.data)
            sources = tuple(s.strip() for s in a.pose.split(",") if s.strip())
            detector_args = parse_kwargs(a.detector_arg)
            for w in widths:
                out = a.out / f"width_{w:g}" if sweep and a.out else a.out
                summaries.append(run(a.detector, a.split, a.frames, sources, a.seed, out, a.data, detector_args,
                                     a.predictions, a.backend, a.breakdown, w))
    except InputError as e:
        return e.status
    for i, summary in enumerate(summaries):
        print(("\n" if i else "") + table(summary))
        if a.breakdown:
            from .evaluate import breakdown_table

            for src, fig in summary["results"].items():
                if "breakdown" in fig:
                    print(f"\n{src}: " + breakdown_table(fig["breakdown"]))
    if sweep:
        print("\n" + sweep_table(summaries))
    if a.json:
        atomic_write_text(a.json, json.dumps({"sweep": summaries} if sweep else summaries[0], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

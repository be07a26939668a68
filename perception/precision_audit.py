"""Why a detector's precision is what it is: its false positives sorted by cause.

    python -m perception.precision_audit [--detector clgo] [--split balanced] [--frames 200] [--pose gt]

Runs the detector on the test frames (as ``perception.benchmark`` does) and, at the metric's best
threshold (``docs/metric.md``), sorts every prediction the metric does not count as right:

* **unmatched**: the assignment gave it no ground-truth lane (a lane where there is none);
* **off**: matched, but fewer than 75 % of its samples lie within 1.5 m of that lane;
* **too long**: matched, and most of its failing samples lie past the ends of the lane's visible
  part (behind a crest or a vehicle, or beyond the lane's end): it is in the right place but runs on.

Then it scores the same predictions once more with every matched one cut at its lane's visible
far end: the F-score and precision a perfect far-end estimate would give (the rest unchanged).
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from . import metrics as M

CAUSES = ("right", "unmatched", "off", "too long")
SHORT_END_M = 90.0  # [m] a lane whose visible part ends before this is "short" in the far-end report


def audit_frame(pred_lanes: list[np.ndarray], probs: np.ndarray, gt_lanes, gt_visibility, threshold: float):
    """Causes of the predictions above ``threshold`` (a list of :data:`CAUSES`), the predictions
    with each matched one cut at its GT lane's visible far end, and the (predicted far end, GT
    visible far end) [m] of each matched prediction above the threshold."""
    pred_lanes = [np.asarray(l, float) for l in pred_lanes]
    st = M.frame_pair_stats(pred_lanes, gt_lanes, gt_visibility)
    gts = M.prepare_gt(gt_lanes, gt_visibility)
    cut = list(pred_lanes)  # the far-end oracle: over all predictions, as the metric's thresholds see them
    for g, j in M.matched_pairs(st, np.ones(len(pred_lanes), bool)):
        inside = pred_lanes[j][:, 1] <= gts[g][:, 1].max()
        if inside.sum() >= 2:
            cut[j] = pred_lanes[j][inside]
    keep = probs > threshold
    causes, ends = [], []
    for j, g, passes, samples in M.judged_predictions(pred_lanes, st, gts, keep):
        if g is None:
            causes.append("unmatched")
            continue
        ends.append((float(pred_lanes[j][:, 1].max()), float(gts[g][:, 1].max())))
        if passes:
            causes.append("right")
        else:  # past the lane's visible part (its end, or out of the range), or off it
            causes.append("too long" if samples["past_end"] + samples["out_of_range"] >= samples["off"] else "off")
    return causes, cut, ends


def audit_records(gt_records: list[dict], pred_records: list[dict]) -> dict:
    """The audit over Apollo-format records (``perception.benchmark.detect``'s)."""
    frames = [(p["laneLines"], np.asarray(p["laneLines_prob"], float), g["laneLines"], g["laneLines_visibility"])
              for g, p in zip(gt_records, pred_records)]
    plain = M.Accumulator()
    for lanes, probs, gl, gv in frames:
        plain.add(lanes, probs, gl, gv)
    summary = plain.summary()
    counts = dict.fromkeys(CAUSES, 0)
    oracle = M.Accumulator()
    ends = []
    for lanes, probs, gl, gv in frames:
        causes, cut, e = audit_frame(lanes, probs, gl, gv, summary["best_threshold"])
        for c in causes:
            counts[c] += 1
        oracle.add(cut, probs, gl, gv)
        ends.extend(e)
    e = np.array(ends).reshape(-1, 2)
    short = e[:, 1] < SHORT_END_M
    end_stats = {name: {"lanes": int(m.sum()), "median_pred_end_m": float(np.median(e[m, 0])) if m.any() else float("nan"),
                        "median_gt_end_m": float(np.median(e[m, 1])) if m.any() else float("nan")}
                 for name, m in (("short", short), ("long", ~short))}
    return {"as_is": summary, "causes": counts, "far_ends_cut": oracle.summary(), "ends": end_stats}


def main(argv=None) -> int:
    from .benchmark import detect, frame_count, load_frames
    from .cli import InputError, input_errors
    from .detector import check_pose_source, create
    from .plugins import parse_kwargs

    p = argparse.ArgumentParser(prog="python -m perception.precision_audit", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--detector", default="clgo")
    p.add_argument("--detector-arg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--split", default="balanced")
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pose", default="gt", choices=("gt", "predicted"))
    a = p.parse_args(argv)
    try:
        with input_errors(errors=(ValueError, KeyError, TypeError)):
            det = create(a.detector, **parse_kwargs(a.detector_arg))
            check_pose_source(det, a.pose, a.detector)
            n = frame_count(a.split, a.frames)
            gt_records, preds, _ = detect(det, load_frames(a.split, n, a.seed), (a.pose,), n, a.split)
            res = audit_records(gt_records, preds[a.pose])
    except InputError as e:
        return e.status
    s, c, o = res["as_is"], res["causes"], res["far_ends_cut"]
    wrong = sum(v for k, v in c.items() if k != "right")
    print(f"detector {a.detector}, split {a.split}, {n} frames, seed {a.seed}, {a.pose} pose; "
          f"best threshold {s['best_threshold']:.2f}: F {s['f_score'] * 100:.1f}, precision {s['precision'] * 100:.1f} %, "
          f"recall {s['recall'] * 100:.1f} %")
    print(f"\n| predictions | count |\n|---|---|\n| right | {c['right']} |")
    for k in CAUSES[1:]:
        print(f"| {k} | {c[k]} ({c[k] / max(1, wrong) * 100:.0f} % of the wrong) |")
    for name, label in (("short", f"visible to < {SHORT_END_M:g} m"), ("long", f"visible to >= {SHORT_END_M:g} m")):
        st = res["ends"][name]
        print(f"matched lanes {label}: {st['lanes']}, median far end predicted {st['median_pred_end_m']:.1f} m, "
              f"true {st['median_gt_end_m']:.1f} m")
    print(f"\nwith every matched lane cut at its GT lane's visible far end: F {o['f_score'] * 100:.1f}, "
          f"precision {o['precision'] * 100:.1f} %, recall {o['recall'] * 100:.1f} % (threshold {o['best_threshold']:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

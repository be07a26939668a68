"""Weights side by side on the trainer's fixed validation set (test frames of the balanced, curves,
hills and rare splits, seed 0: ``train.VALIDATION_SHARES``): the numbers that decide whether new
weights replace the shipped ones.

    python -m perception.clgo.compare perception/clgo/weights/clgo.pt runs/new.pt [--frames 192] [--json out.json] [--mirror-tta]

Columns (lower is better unless marked): stage 1's height and pitch error, stage 1's auxiliary
lanes and stage 2's lanes (mean |dX| + |dZ| [m] of matched lanes) with the true pose and with the
predicted pose, stage 2's query-level precision and recall at probability 0.5 (higher is better),
the error of stage 2's far lane ends with the true pose [m], stage 2's |dX| + |dZ| at Y <= 20 m
with the true pose [m] (what the agent steers by), and the benchmark's own figures on the
same frames (``perception.benchmark``, the standard 3D-lane metric): F-score and precision [%] at
the best threshold with the true and the predicted pose (higher is better), over all the frames and
the F with the predicted pose and stage 1's mean |pitch error| [deg] and |height error| [cm] per split,
and the near-range F (the predicted pose, both the true and the detected lines cut at Y <= 50 m: the road
the agents steer and brake by; not the gate, which stays the full F pred), and the F with oracle ends
(the predicted pose, each detected line cut where it first leaves its nearest true line by the
metric's 1.5 m beyond 10 m, as ``--bound-target reach`` trains the bounds head to: how much of the
F the lines' far ends cost, an upper bound of what better ends can give). The query-level
precision counts a query right when it is matched to a lane at all; the metric's also needs 75 % of
the lane's length within 1.5 m, so an overlong lane fails it.
Accepts exported weights and training checkpoints alike.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

import torch

from clgo_env.atomic import atomic_write_text
from .checkpoint import load_model
from .losses import SetCriterion
from .train import VAL_KEYS, VALIDATION_FRAMES, VALIDATION_SHARES, validate, validation_frames, validation_set

#: the range of the near-range F (``metric_f_pred_near``): the standard metric with the true and the
#: detected lines both cut at this Y, the part of the road the agents steer and brake by; the full F
#: weighs the 50-100 m where a lane's far end is least certain as much as the near field
NEAR_RANGE_M = 50.0

COLUMNS = {"val_err_h_m": ("height [cm]", 100.0), "val_err_phi_deg": ("pitch [deg]", 1.0),
           "val_s1_pts": ("s1 lanes [m]", 1.0), "val_s2_pts": ("s2 lanes gt [m]", 1.0),
           "val_s2_pts_pred": ("s2 lanes pred [m]", 1.0), "val_s2_precision": ("precision", 1.0),
           "val_s2_recall": ("recall", 1.0), "val_s2_end_m": ("s2 far end gt [m]", 1.0),
           "val_s2_near": ("s2 near gt [m]", 1.0), "val_s2_ghosts": ("s2 ghosts/frame", 1.0),
           "metric_f_gt": ("F gt [%]", 1.0), "metric_precision_gt": ("P gt [%]", 1.0),
           "metric_f_pred": ("F pred [%]", 1.0), "metric_precision_pred": ("P pred [%]", 1.0),
           "metric_f_pred_near": (f"F pred <={NEAR_RANGE_M:.0f} m", 1.0),
           "metric_f_pred_reach": ("F pred oracle ends", 1.0)}
COLUMNS.update({f"metric_f_pred_{split}": (f"F pred {split}", 1.0) for split, _ in VALIDATION_SHARES})
COLUMNS.update({f"pitch_deg_{split}": (f"pitch {split}", 1.0) for split, _ in VALIDATION_SHARES})
COLUMNS.update({f"height_m_{split}": (f"height {split} [cm]", 100.0) for split, _ in VALIDATION_SHARES})
KEYS = (*VAL_KEYS, "metric_f_gt", "metric_precision_gt", "metric_f_pred", "metric_precision_pred", "metric_f_pred_near",
        "metric_f_pred_reach",
        *(f"metric_f_pred_{split}" for split, _ in VALIDATION_SHARES),
        *(f"pitch_deg_{split}" for split, _ in VALIDATION_SHARES), *(f"height_m_{split}" for split, _ in VALIDATION_SHARES))


def clip_records(gt_records: list[dict], pred_records: list[dict], y_max: float) -> tuple[list[dict], list[dict]]:
    """Copies of the Apollo-format records with every lane cut at ``Y <= y_max``: true points beyond
    it made invisible, detected lanes cut there (a lane starting beyond it keeps its first two
    points, which the metric then counts as a line outside the range)."""
    import copy

    gt, pred = copy.deepcopy(gt_records), copy.deepcopy(pred_records)
    for rec in gt:
        rec["laneLines_visibility"] = [[v if pt[1] <= y_max else 0 for v, pt in zip(vis, line)]
                                       for vis, line in zip(rec["laneLines_visibility"], rec["laneLines"])]
    for rec in pred:
        cut = ([pt for pt in line if pt[1] <= y_max] for line in rec["laneLines"])
        rec["laneLines"] = [c if len(c) >= 2 else line[:2] for c, line in zip(cut, rec["laneLines"])]
    return gt, pred


def trim_at_reach(gt_records: list[dict], pred_records: list[dict]) -> list[dict]:
    """Copies of the detected records with every lane cut where it first leaves the true line it
    matches best (most samples within 1.5 m over their common Y range) by
    :data:`perception.clgo.losses.REACH_M` beyond :data:`~perception.clgo.losses.REACH_FROM_M`
    (:func:`perception.clgo.losses.reach`, the training target of ``--bound-target reach``); a lane
    with no true line within 1.5 m anywhere is left whole. The true lines are the metric's own
    (:func:`perception.metrics.prepare_gt`: visible points in its range)."""
    import copy

    from perception.metrics import prepare_gt

    from .losses import REACH_M, reach

    out = copy.deepcopy(pred_records)
    for g, rec in zip(gt_records, out):
        truth = [t[np.argsort(t[:, 1])] for t in prepare_gt(g["laneLines"], g["laneLines_visibility"])]
        lanes = []
        for line in rec["laneLines"]:
            L = np.asarray(line, float)
            if not np.all(np.diff(L[:, 1]) > 0):  # not a line sampled along Y: left whole
                lanes.append(line)
                continue
            if L.shape[1] == 2:
                L = np.concatenate([L, np.zeros((len(L), 1))], 1)
            best = None
            for t in truth:
                inside = (L[:, 1] >= t[0, 1]) & (L[:, 1] <= t[-1, 1])
                if inside.sum() < 2:
                    continue
                d = np.hypot(L[:, 0] - np.interp(L[:, 1], t[:, 1], t[:, 0]), L[:, 2] - np.interp(L[:, 1], t[:, 1], t[:, 2]))
                score = np.mean(d[inside] < REACH_M)
                if score > 0 and (best is None or score > best[0]):
                    best = (score, d, inside)
            if best is None:
                lanes.append(line)
                continue
            end = float(reach(torch.tensor(best[1])[None], torch.tensor(best[2])[None], torch.tensor(L[:, 1]))[0])
            keep = [pt for pt, y in zip(line, L[:, 1]) if y <= end]
            lanes.append(keep if len(keep) >= 2 else list(line[:2]))
        rec["laneLines"] = lanes
    return out


def compare(paths: list[str], frames: int = VALIDATION_FRAMES, mirror_tta: bool = False) -> dict[str, dict[str, float]]:
    """Validation figures of every weights file in ``paths`` (:data:`KEYS`); with ``mirror_tta``
    also a row ``"<path> +mirror"`` per file: the benchmark's figures of the detector with
    ``mirror_tta=True`` (:mod:`perception.clgo.tta`), the model's own figures as the file's."""
    from perception.detector import create

    rendered = validation_frames(frames)  # rendered once for every weights file
    val = validation_set(frames, rendered)
    out = {}
    for path in paths:
        model = load_model(path)
        out[path] = validate(model, SetCriterion(model.cfg.intrinsics), val)
        out[path].update(metric_figures(create("clgo", weights=path), rendered))
        if mirror_tta:
            out[f"{path} +mirror"] = {**out[path], **metric_figures(create("clgo", weights=path, mirror_tta=True), rendered)}
    return out


def metric_figures(detector, rendered) -> dict[str, float]:
    """The standard metric's figures of ``detector`` on the ``rendered`` validation frames (the
    ``metric_*``, ``pitch_deg_*`` and ``height_m_*`` keys of :data:`KEYS`)."""
    from perception.benchmark import detect
    from perception.metrics import evaluate_records

    split_of = [f.raw_file.split("/")[1].rsplit("_", 1)[0] for f in rendered]
    out = {}
    gt_records, preds, _ = detect(detector, rendered, ("gt", "predicted"))
    for src, tag in (("gt", "gt"), ("predicted", "pred")):
        lanes = evaluate_records(gt_records, preds[src], f"{src} predictions")["laneLines"]
        out[f"metric_f_{tag}"] = lanes["f_score"] * 100
        out[f"metric_precision_{tag}"] = lanes["precision"] * 100
    near_gt, near_pred = clip_records(gt_records, preds["predicted"], NEAR_RANGE_M)
    out["metric_f_pred_near"] = evaluate_records(near_gt, near_pred, "near-range predictions")["laneLines"]["f_score"] * 100
    reach_pred = trim_at_reach(gt_records, preds["predicted"])
    out["metric_f_pred_reach"] = evaluate_records(gt_records, reach_pred, "oracle-end predictions")["laneLines"]["f_score"] * 100
    for split, _ in VALIDATION_SHARES:
        idx = [i for i, s in enumerate(split_of) if s == split]
        lanes = evaluate_records([gt_records[i] for i in idx], [preds["predicted"][i] for i in idx],
                                 f"{split} predictions")["laneLines"]
        out[f"metric_f_pred_{split}"] = lanes["f_score"] * 100
        out[f"pitch_deg_{split}"] = math.degrees(float(np.mean(
            [abs(preds["predicted"][i]["cam_pitch"] - gt_records[i]["cam_pitch"]) for i in idx])))
        out[f"height_m_{split}"] = float(np.mean(
            [abs(preds["predicted"][i]["cam_height"] - gt_records[i]["cam_height"]) for i in idx]))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m perception.clgo.compare", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("weights", nargs="+")
    p.add_argument("--frames", type=int, default=VALIDATION_FRAMES,
                   help=f"validation frames (the trainer logs {VALIDATION_FRAMES})")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None, help="also write the figures here")
    p.add_argument("--mirror-tta", action="store_true",
                   help="also a row per weights file with the detector's mirror test-time augmentation "
                        "(--detector-arg mirror_tta=true; perception/clgo/tta.py)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    try:
        res = compare(a.weights, a.frames, a.mirror_tta)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    width = max(len(w) for w in res) + 2
    print(f"{'weights':<{width}}" + "".join(f"{COLUMNS[k][0]:>19}" for k in KEYS))
    for path, r in res.items():
        print(f"{path:<{width}}" + "".join(f"{r[k] * COLUMNS[k][1]:>19.3f}" for k in KEYS))
    if a.json:
        atomic_write_text(a.json, json.dumps({"frames": a.frames, "weights": res}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Score Apollo-format predictions against ground truth with the standard 3D-lane metric.

    python -m perception.evaluate GT.json PRED.json [--json OUT] [--breakdown]

``--breakdown`` says what became of every true line and every prediction at the best threshold
(matched; assigned but failing the 75 % test; unassigned; a true line outside the lateral range)
and where the partly matched predictions' samples lie (docs/metric.md, "What a split's F loses").
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .cli import InputError, check_output_file, input_errors
from .io import atomic_write_text
from .metrics import evaluate_files, fmt

COLUMNS = ("f_score", "recall", "precision", "ap", "x_error_near", "x_error_far", "z_error_near", "z_error_far")


def table(result: dict) -> str:
    head = f"{'lines':<12}" + "".join(f"{c:>14}" for c in COLUMNS)
    rows = [head]
    for kind in ("laneLines", "centerLines"):
        if kind in result:
            r = result[kind]
            rows.append(f"{kind:<12}" + "".join(
                f"{fmt(r[c], 100 if c in ('f_score', 'recall', 'precision', 'ap') else 1, 2 if 'error' not in c else 3):>14}"
                for c in COLUMNS))
    pose = result["pose"]
    rows.append(f"frames {result['frames']}   height error {fmt(pose['height_error_m'], 100, 2)} cm   "
                f"pitch error {fmt(pose['pitch_error_deg'], 1, 3)} deg   "
                f"bias {fmt(pose['height_bias_m'], 100, 2)} cm, {fmt(pose['pitch_bias_deg'], 1, 3)} deg")
    return "\n".join(rows)


def breakdown_table(b: dict) -> str:
    n_gt = b["gt_matched"] + b["gt_partial"] + b["gt_missed"] + b["gt_outside"]
    n_pred = b["pred_matched"] + b["pred_partial"] + b["pred_unassigned"]
    n_smp = b["partial_close"] + b["partial_off"] + b["partial_past_end"] + b["partial_out_of_range"]

    def share(k, n):
        return f"{b[k]:>6}  {100 * b[k] / n if n else float('nan'):5.1f} %"

    rows = [f"at threshold {b['threshold']:.2f}",
            f"true lines {n_gt}:  matched {share('gt_matched', n_gt)}   partly {share('gt_partial', n_gt)}   "
            f"missed {share('gt_missed', n_gt)}   outside |x|<=10 {share('gt_outside', n_gt)}",
            f"predictions {n_pred}:  matched {share('pred_matched', n_pred)}   partly {share('pred_partial', n_pred)}   "
            f"unassigned {share('pred_unassigned', n_pred)}",
            f"partly matched predictions' samples {n_smp}:  within 1.5 m {share('partial_close', n_smp)}   "
            f"off {share('partial_off', n_smp)}   past the true line's end {share('partial_past_end', n_smp)}   "
            f"true line out of |x|<=10 {share('partial_out_of_range', n_smp)}",
            f"F if every assigned pair passed the 75 % tests: {100 * b['f_if_partial_matched']:.2f}"]
    q = b.get("bend_ratio_quartiles")
    rows.append(f"assigned pairs on a bend (R <= 1000 m) {b.get('bend_pairs', 0)}:  the prediction's curvature / the true "
                "line's: " + (f"median {q[1]:.2f} (quartiles {q[0]:.2f}-{q[2]:.2f})" if q else "-"))
    return "\n".join(rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m perception.evaluate", description=__doc__)
    p.add_argument("gt", type=Path)
    p.add_argument("pred", type=Path)
    p.add_argument("--json", type=Path, help="write the figures as JSON here")
    p.add_argument("--breakdown", action="store_true",
                   help="what became of each true line and prediction at the best threshold")
    p.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    args = p.parse_args(argv)
    try:
        with input_errors(args.debug, (ValueError, OSError)):
            check_output_file(args.json)
            result = evaluate_files(args.gt, args.pred, breakdown=args.breakdown)
    except InputError as e:
        return e.status
    print(table(result))
    if args.breakdown:
        print(breakdown_table(result["laneLines"]["breakdown"]))
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

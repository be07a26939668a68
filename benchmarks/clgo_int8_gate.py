"""The int8 gate: may an int8 CLGo replace fp32 in ONNX Runtime? Accuracy and speed in one run.

    python benchmarks/clgo_int8_gate.py [--frames 200] [--calibration 64] [--repeats 3] [--threads 2]

Each stage's graph (``perception/clgo/runtime.py``) is quantised statically by ONNX Runtime's
tools (QDQ, int8 weights per output channel, uint8 activations; the convolutions only: with the transformer and the heads quantised too, stage 2 found no lane at all in a first trial), with
``--calibration`` frames of the balanced *training* split (stage 2 calibrated on the IPMs of their
true poses). Two candidates against fp32 ONNX:

* ``int8 stage 2``: stage 1 (the pose) in fp32, stage 2 (the lanes) in int8;
* ``int8 both``: both stages in int8.

On ``--frames`` balanced test frames with the predicted pose: the mean absolute change of the
estimated pitch [deg] and height [cm] against fp32, the F-score (the benchmark's metric) and its
change, and the detector call's rate (median over round-robin repeats) as a ratio to fp32's.
The gate (the runtime offers int8 only where it passes): pitch change <= 0.01 deg, height change
<= 0.5 cm and |F change| <= 0.2. Exit status 0 whatever the verdict (it is a measurement).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

GATE = {"pitch_deg": 0.01, "height_cm": 0.5, "f": 0.2}


def quantise(graph: Path, out: Path, feeds: list[dict]) -> Path:
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter(feeds)

        def get_next(self):
            return next(self.it, None)

    pre = out.with_suffix(".pre.onnx")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        quant_pre_process(str(graph), str(pre), skip_symbolic_shape=True)
        quantize_static(str(pre), str(out), Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                        weight_type=QuantType.QInt8, activation_type=QuantType.QUInt8,
                        op_types_to_quantize=["Conv"])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--calibration", type=int, default=64)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)

    from perception.clgo.runtime import onnx_available

    if not onnx_available():
        print("ONNX Runtime is not installed: pip install 'clgo-env[fast]'", file=sys.stderr)
        return 2
    from clgo_env.dataset import render_sample
    from perception.benchmark import detect, figures, load_frames
    from perception.clgo.detector import CLGoDetector, OnnxStages
    from perception.metrics import evaluate_records
    from perception.types import FrameInput

    torch.set_num_threads(a.threads)
    fp32 = CLGoDetector(runtime="onnx", threads=a.threads)
    work = Path(tempfile.mkdtemp(prefix="clgo_int8_"))
    calib = [render_sample("balanced", "train", 0, i) for i in range(a.calibration)]
    s1 = quantise(fp32.stages.graphs[0], work / "stage1.int8.onnx", [{"image": f.image[None]} for f in calib])
    s2 = quantise(fp32.stages.graphs[1], work / "stage2.int8.onnx",
                  [{"image": f.image[None], "h": np.float32([f.cam_height]), "phi": np.float32([f.cam_pitch])}
                   for f in calib])
    candidates = {"fp32": fp32}
    for name, graphs in (("int8 stage 2", (fp32.stages.graphs[0], s2)), ("int8 both", (s1, s2))):
        det = CLGoDetector(runtime="onnx", threads=a.threads)
        det.stages = OnnxStages(graphs, fp32.stages.cfg, a.threads)
        candidates[name] = det

    frames = list(load_frames("balanced", a.frames, 0))
    rows = {}
    for name, det in candidates.items():
        gt, preds, errors = detect(det, frames, ["predicted"])
        fig = figures(evaluate_records(gt, preds["predicted"], name))
        poses = np.array([[r["cam_height"], r["cam_pitch"]] for r in preds["predicted"]])
        rows[name] = {"f": fig["f_score"], "poses": poses}
    rates = {name: [] for name in candidates}
    images = [f.image for f in frames[:8]]
    for _ in range(a.repeats):
        for name, det in candidates.items():
            t = time.perf_counter()
            for _ in range(3):
                for img in images:
                    frame = FrameInput(img)
                    det.detect(frame, det.estimate_pose(frame))
            rates[name].append(3 * len(images) / (time.perf_counter() - t))
    base = rows["fp32"]
    base_rate = statistics.median(rates["fp32"])
    print(f"{a.frames} balanced test frames, predicted pose, {a.threads} threads; calibration: {a.calibration} "
          f"balanced training frames; gate: pitch <= {GATE['pitch_deg']} deg, height <= {GATE['height_cm']} cm, "
          f"|F change| <= {GATE['f']}")
    print(f"{'runtime':<14}{'pitch change':>14}{'height change':>15}{'F':>7}{'F change':>10}{'calls/s':>9}"
          f"{'ratio':>7}  gate")
    for name, r in rows.items():
        dpitch = float(np.degrees(np.abs(r["poses"][:, 1] - base["poses"][:, 1]).mean()))
        dh = float(100 * np.abs(r["poses"][:, 0] - base["poses"][:, 0]).mean())
        df = r["f"] - base["f"]
        rate = statistics.median(rates[name])
        ok = dpitch <= GATE["pitch_deg"] and dh <= GATE["height_cm"] and abs(df) <= GATE["f"]
        verdict = "-" if name == "fp32" else ("pass" if ok else "FAIL")
        print(f"{name:<14}{dpitch:>10.3f} deg{dh:>12.2f} cm{r['f']:>7.1f}{df:>+10.2f}{rate:>9.1f}"
              f"{rate / base_rate:>7.2f}  {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

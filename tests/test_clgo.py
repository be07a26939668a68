"""CLGo: model shapes, matcher, losses (zero for perfect predictions, gradients to the pose),
checkpoint errors, and the registered detector."""
import math

import numpy as np
import pytest
import torch

from clgo_env.dataset import render_sample
from perception.clgo import checkpoint
from perception.clgo.data import Y_STEPS as Y_STEPS_PAPER, collate, frame_to_sample
from perception.clgo.losses import SetCriterion, total
from perception.clgo.matcher import HungarianMatcher
from perception.clgo.model import BOUND_MAX, CLGo, CLGoConfig, LaneOutput


@pytest.fixture(scope="module")
def batch():
    return collate([frame_to_sample(render_sample("balanced", "test", 0, i)) for i in range(2)])


def perfect_output(batch, M=7):
    """Queries whose polynomials are the targets: the batch's lane targets are rewritten from them."""
    g = torch.Generator().manual_seed(1)
    B = batch["xz"].shape[0]
    xc = torch.randn(B, M, 4, generator=g) * torch.tensor([0.3, 0.2, 0.1, 0.05])
    zc = torch.randn(B, M, 4, generator=g) * torch.tensor([0.1, 0.5, 0.3, 0.1])
    out = LaneOutput(torch.tensor([10.0, -10.0]).repeat(B, M, 1), xc, zc, torch.zeros(B, M, 2))
    from perception.clgo.model import lane_points
    X, Z = lane_points(out, batch["y"])
    for b in range(B):
        n = int(batch["lane_mask"][b].sum())
        batch["xz"][b, :n] = torch.stack([X[b, :n], Z[b, :n]], -1)
        out.logits[b, :n] = torch.tensor([-10.0, 10.0])
        out.bounds[b, :n] = batch["bounds"][b, :n]
    out.bound_logits = torch.logit(out.bounds / BOUND_MAX, eps=1e-6)
    return out


def test_param_count_and_macs_match_the_paper():
    from torch.utils.flop_counter import FlopCounterMode

    m = CLGo().eval()
    params = sum(p.numel() for p in m.parameters()) / 1e6
    assert abs(params - 1.528) / 1.528 < 0.10
    with FlopCounterMode(display=False) as fc:
        m(torch.zeros(1, 3, 360, 480))
    assert abs(fc.get_total_flops() / 2e9 - 0.497) / 0.497 < 0.10
    for cfg in (CLGoConfig(head="fc"), CLGoConfig(ipm_on="features")):
        out = CLGo(cfg).eval()(torch.zeros(1, 3, 360, 480))
        assert out.stage2.x_coef.shape == (1, 7, 4) and out.height.shape == (1,)


def test_perfect_prediction_has_zero_regression_loss(batch):
    out = perfect_output(batch)
    crit = SetCriterion(CLGoConfig().intrinsics)
    l = crit.stage1(out, batch["h"], batch["phi"], batch)
    for k in ("pts", "bnd", "cam_h", "cam_phi", "grd", "img"):
        assert float(l[k]) < 1e-4, (k, float(l[k]))


def test_matching_is_invariant_to_permuting_queries(batch):
    out = perfect_output(batch)
    perm = torch.randperm(7, generator=torch.Generator().manual_seed(0))
    shuffled = LaneOutput(out.logits[:, perm], out.x_coef[:, perm], out.z_coef[:, perm], out.bounds[:, perm],
                          bound_logits=out.bound_logits[:, perm])
    m = HungarianMatcher()
    a, b = m(out, batch), m(shuffled, batch)
    for (qa, ga), (qb, gb) in zip(a, b):
        assert sorted(zip(gb.tolist(), perm[qb].tolist())) == sorted(zip(ga.tolist(), qa.tolist()))
    crit = SetCriterion(CLGoConfig().intrinsics)
    la, lb = crit.stage2(out, batch), crit.stage2(shuffled, batch)
    assert float(total(la)) == pytest.approx(float(total(lb)), rel=1e-5)


def test_gradients_reach_pose_through_geometry_losses(batch):
    out = perfect_output(batch)
    h = (batch["h"] + 0.1).requires_grad_(True)
    phi = (batch["phi"] + 0.02).requires_grad_(True)
    crit = SetCriterion(CLGoConfig().intrinsics)
    idx = crit.matcher(out, batch)
    g = crit.geometry_losses(out, h, phi, batch, idx)
    for k in ("grd", "img"):
        gh, gp = torch.autograd.grad(g[k], (h, phi), retain_graph=True)
        assert gh.abs().sum() > 0 and gp.abs().sum() > 0, k


def test_batch_of_one_equals_same_sample_in_batch(batch):
    torch.manual_seed(0)
    m = CLGo().eval()
    with torch.no_grad():
        x = m.normalise(batch["image"])
        both = m(x)
        one = m(x[1:2])
    assert torch.allclose(both.stage2.x_coef[1], one.stage2.x_coef[0], atol=1e-4)
    assert torch.allclose(both.height[1], one.height[0], atol=1e-5)


def test_checkpoint_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        checkpoint.load_model(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="corrupt"):
        checkpoint.load_model(bad)
    m = CLGo(CLGoConfig(head="fc"))
    opt = torch.optim.Adam(m.parameters())
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, [10])
    ck = tmp_path / "ck.pt"
    checkpoint.save_training(ck, m, opt, sched, 3, {})
    with pytest.raises(ValueError, match="another CLGo config.*head"):
        checkpoint.load_model(ck, CLGoConfig())
    w = checkpoint.export_weights(ck, tmp_path / "w.pt")
    assert checkpoint.load_model(w).cfg.head == "fc"


def test_clgo_detector_interface(tmp_path):
    from perception.detector import FrameInput, Pose, create, run_detector

    m = CLGo()
    opt = torch.optim.Adam(m.parameters())
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, [10])
    checkpoint.save_training(tmp_path / "ck.pt", m, opt, sched, 0, {})
    det = create("clgo", weights=str(tmp_path / "ck.pt"))
    f = render_sample("balanced", "test", 0, 0)
    d = run_detector(det, FrameInput(f.image), None)
    assert d.error is None and d.estimated_pose is not None and len(d.lanes) == 7
    assert 1.0 <= d.estimated_pose.height_m <= 2.2
    d2 = run_detector(det, FrameInput(f.image), Pose(1.6, math.radians(3)))
    assert d2.pose == Pose(1.6, math.radians(3))
    bad = run_detector(det, FrameInput(f.image[:100]), None)
    assert "expects uint8 frames of shape (360, 480, 3)" in bad.error
    lanes, est = det.detect_batch([f.image, f.image])
    assert len(lanes) == 2 and len(est) == 2
    s1 = create("clgo-stage1", weights=str(tmp_path / "ck.pt"))
    assert run_detector(s1, FrameInput(f.image), None).error is None


def test_inference_layouts_compute_what_the_trained_model_does(batch):
    """The detector's default layout (batch norms folded, channels-last) gives the lanes and pose of
    the model as trained, to float rounding; trained batch-norm statistics are what folding uses."""
    torch.manual_seed(0)
    ref = CLGo(CLGoConfig.recommended())
    for mod in ref.modules():  # non-trivial running statistics and affine parameters
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.5, 0.5)
            mod.running_var.uniform_(0.5, 2.0)
            torch.nn.init.uniform_(mod.weight, 0.5, 1.5)
            torch.nn.init.uniform_(mod.bias, -0.2, 0.2)
    ref.eval()
    x = ref.normalise(batch["image"])
    pose = (torch.tensor([1.5, 1.7]), torch.tensor([0.02, 0.05]))
    with torch.inference_mode():
        want = ref(x, pose=pose)
        for layout in ("channels-last", "fused-cl"):
            m = CLGo(ref.cfg)
            m.load_state_dict(ref.state_dict())
            got = m.for_inference(layout)(x, pose=pose)
            for a, b in ((got.height, want.height), (got.pitch, want.pitch), (got.stage2.x_coef, want.stage2.x_coef),
                         (got.stage2.z_coef, want.stage2.z_coef), (got.stage2.logits, want.stage2.logits)):
                torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="layout must be one of"):
        CLGo().for_inference("int8")


@pytest.mark.parametrize("stage", ["2", "joint"])
def test_training_resumes_exactly(tmp_path, stage):
    from perception.clgo.train import parse_args, train

    base = ["--batch", "2", "--views", "2", "--workers", "0", "--val-frames", "2", "--val-every", "1000",
            "--ckpt-every", "2", "--stage", stage, "--steps", "3"]
    train(parse_args(base + ["--out", str(tmp_path / "a")]))
    train(parse_args(base + ["--out", str(tmp_path / "b"), "--stop-at", "2"]))
    train(parse_args(base + ["--out", str(tmp_path / "b"), "--resume"]))
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["model"]
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert (tmp_path / "a" / "log.csv").exists()


def test_a_resume_takes_the_runs_own_arguments_and_refuses_others(tmp_path):
    """``--out DIR --resume`` alone continues a run started with non-default options exactly (the
    saved arguments, not the defaults); an option given with another value than the run's is
    refused in one line naming it."""
    from perception.clgo.train import parse_args, train

    control = ["--workers", "0", "--val-frames", "2", "--val-every", "1000", "--ckpt-every", "2"]
    recipe = ["--batch", "2", "--views", "2", "--steps", "3", "--lr", "0.002", "--heading-std-deg", "2.5",
              "--lane-jitter-m", "1.0"]
    train(parse_args(control + recipe + ["--out", str(tmp_path / "a")]))
    train(parse_args(control + recipe + ["--out", str(tmp_path / "b"), "--stop-at", "2"]))
    resumed = parse_args(["--out", str(tmp_path / "b"), "--resume", "--workers", "0", "--ckpt-every", "2"])
    assert (resumed.recipe.lr, resumed.heading_std_deg, resumed.steps) == (0.002, 2.5, 3)
    train(resumed)
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["model"]
    for k in a:
        assert torch.equal(a[k], b[k]), k
    with pytest.raises(SystemExit):
        parse_args(["--out", str(tmp_path / "b"), "--resume", "--lr", "0.01"])


def test_stage_runs_train_only_their_stage_and_merge_on_export(tmp_path):
    from perception.clgo.train import main, parse_args, train

    base = ["--batch", "2", "--views", "2", "--workers", "0", "--val-frames", "2", "--steps", "2"]
    init = tmp_path / "init.pt"
    m = CLGo(CLGoConfig.recommended())
    opt = torch.optim.Adam(m.parameters())
    checkpoint.save_training(init, m, opt, torch.optim.lr_scheduler.MultiStepLR(opt, [10]), 0, {})
    train(parse_args(base + ["--out", str(tmp_path / "s1"), "--stage", "1", "--init", str(init)]))
    train(parse_args(base + ["--out", str(tmp_path / "s2"), "--stage", "2", "--init", str(init)]))
    s1 = torch.load(tmp_path / "s1" / "checkpoint.pt", weights_only=True)["model"]
    s2 = torch.load(tmp_path / "s2" / "checkpoint.pt", weights_only=True)["model"]
    w0 = m.state_dict()
    assert torch.equal(s1["stage2.lanes.cls.weight"], w0["stage2.lanes.cls.weight"])  # stage 2 untouched
    assert not torch.equal(s1["stage1.lanes.cls.weight"], w0["stage1.lanes.cls.weight"])
    assert torch.equal(s2["stage1.lanes.cls.weight"], w0["stage1.lanes.cls.weight"])
    assert not torch.equal(s2["stage2.lanes.cls.weight"], w0["stage2.lanes.cls.weight"])
    dest = tmp_path / "w.pt"
    assert main(["--export", str(dest), "--out", str(tmp_path / "s1"), "--stage2-from", str(tmp_path / "s2")]) == 0
    merged = checkpoint.load_model(dest).state_dict()
    for k in ("stage1.lanes.cls.weight", "stage2.lanes.cls.weight"):
        src = s1 if k.startswith("stage1") else s2
        assert torch.allclose(merged[k], src[k].half().float())


def test_stage2_can_train_on_stage_ones_own_pose_and_leave_stage_one_as_it_was(tmp_path, batch):
    """``--stage1-pose-p 1``: stage 2's IPM pose is stage 1's eval-mode estimate on every frame
    (not the true pose); training leaves stage 1's weights and batch-norm statistics unchanged;
    the option is refused outside [0, 1] and outside ``--stage 2``."""
    from perception.clgo.train import Trainer, parse_args, train

    base = ["--batch", "2", "--views", "2", "--workers", "0", "--val-frames", "2", "--val-every", "1000",
            "--steps", "2", "--out", str(tmp_path / "a")]
    tr = Trainer(parse_args(base + ["--stage1-pose-p", "1"]))
    before = {k: v.clone() for k, v in tr.model.stage1.state_dict().items()}
    images = tr.model.normalise(batch["image"])
    h, phi = tr.stage1_pose(images, batch["h"], batch["phi"], torch.Generator().manual_seed(0))
    assert tr.model.stage1.training  # back in training mode after the estimate
    tr.model.eval()
    with torch.no_grad():
        _, (want_h, want_phi), _ = tr.model.stage1(images)
    torch.testing.assert_close(h, want_h)
    torch.testing.assert_close(phi, want_phi)
    assert not torch.allclose(h, batch["h"])
    train(parse_args(base + ["--stage1-pose-p", "1"]))
    after = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)["model"]
    for k, v in before.items():
        assert torch.equal(after[f"stage1.{k}"], v), k
    for bad in (["--stage1-pose-p", "1.5"], ["--stage1-pose-p", "0.5", "--stage", "joint"]):
        with pytest.raises(SystemExit):
            parse_args(base + bad)


def test_clgo_runs_in_the_loop_with_every_pose_source(tmp_path):
    import run_eval

    w = tmp_path / "ck.pt"
    m = CLGo()
    opt = torch.optim.Adam(m.parameters())
    checkpoint.save_training(w, m, opt, torch.optim.lr_scheduler.MultiStepLR(opt, [10]), 0, {})
    r = {pose: run_eval.run_episode(run_eval.Job("speed_bumps", "clgo", pose, 0, 0,
                                                 detector_args=(("weights", str(w)),), max_steps=3))
         for pose in ("gt", "predicted", "tracked")}
    assert all(x["steps"] == 3 and x["detector_errors"] == 0 for x in r.values())
    assert r["gt"]["pitch_rms_error_deg"] < 1e-9  # the true pose, lagged as it is used
    assert r["predicted"]["pitch_rms_error_deg"] > 0.01 and math.isfinite(r["tracked"]["pitch_rms_error_deg"])


def test_the_features_variant_detects_through_the_detector(tmp_path):
    from perception.detector import FrameInput, Pose, create, run_detector

    m = CLGo(CLGoConfig(ipm_on="features"))
    opt = torch.optim.Adam(m.parameters())
    w = tmp_path / "feat.pt"
    checkpoint.save_training(w, m, opt, torch.optim.lr_scheduler.MultiStepLR(opt, [10]), 0, {})
    det = create("clgo", weights=str(w))
    f = render_sample("balanced", "test", 0, 0)
    d = run_detector(det, FrameInput(f.image), Pose(1.6, math.radians(3)))
    assert d.error is None and len(d.lanes) == 7
    lanes, _ = det.detect_batch([f.image], [Pose(1.6, math.radians(3))])
    assert np.allclose(lanes[0][0].points, d.lanes[0].points, atol=1e-5)


def test_init_from_another_basis_keeps_what_the_model_computes(tmp_path):
    from perception.clgo.checkpoint import load_init

    src = CLGo(CLGoConfig.paper()).eval()
    opt = torch.optim.Adam(src.parameters())
    w = tmp_path / "paper.pt"
    checkpoint.save_training(w, src, opt, torch.optim.lr_scheduler.MultiStepLR(opt, [10]), 0, {})
    dst = CLGo(CLGoConfig.recommended()).eval()
    load_init(dst, str(w))
    x = torch.rand(1, 3, 360, 480)
    a, b = src(x), dst(x)
    for u, v in ((a.stage1, b.stage1), (a.stage2, b.stage2)):
        assert torch.allclose(u.x_coef, v.x_coef, atol=1e-5) and torch.allclose(u.z_coef, v.z_coef, atol=1e-5)
    assert torch.allclose(a.pitch, b.pitch)


def test_pose_rows_branch_starts_as_a_no_op_and_then_moves_the_pose(tmp_path):
    """Weights without the stride-16 pose branch load into a model with it and give the same pose;
    once its last layer is non-zero the branch changes the pose (it is wired in), in every layout."""
    import dataclasses

    from perception.clgo.checkpoint import load_init

    torch.manual_seed(0)
    src = CLGo(CLGoConfig.recommended()).eval()
    opt = torch.optim.Adam(src.parameters())
    w = tmp_path / "plain.pt"
    checkpoint.save_training(w, src, opt, torch.optim.lr_scheduler.MultiStepLR(opt, [10]), 0, {})
    dst = CLGo(dataclasses.replace(CLGoConfig.recommended(), pose_rows=True)).eval()
    load_init(dst, str(w))
    x = torch.rand(2, 3, 360, 480)
    with torch.no_grad():
        a, b = src(x, run_stage2=False), dst(x, run_stage2=False)
        torch.testing.assert_close(a.pitch, b.pitch)
        torch.testing.assert_close(a.height, b.height)
        torch.nn.init.normal_(dst.stage1.pose_rows.mlp[-1].weight, std=0.5)
        moved = dst(x, run_stage2=False)
        assert (moved.pitch - a.pitch).abs().min() > 1e-4
        fused = CLGo(dst.cfg)
        fused.load_state_dict(dst.state_dict())
        torch.testing.assert_close(fused.for_inference("fused-cl")(x, run_stage2=False).pitch, moved.pitch,
                                   rtol=1e-4, atol=1e-5)
    assert sum(p.numel() for p in dst.stage1.pose_rows.parameters()) < 0.05 * sum(p.numel() for p in src.parameters())


def test_gpu_training_script_runs_on_the_cpu_with_a_tiny_budget(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "gpu"
    env = {"PATH": str(Path(sys.executable).parent) + ":/usr/bin:/bin", "PYTHON": sys.executable}
    r = subprocess.run(["bash", str(root / "scripts" / "train_on_gpu.sh"), str(out), "0.02", "cpu", "0",
                        "--batch", "2", "--views", "2", "--val-frames", "2", "--threads", "1"],
                       cwd=root, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    for stage in ("s1", "s2"):
        assert (out / stage / "checkpoint.pt").exists() and (out / stage / "log.csv").exists()
    model = checkpoint.load_model(out / "clgo.pt")
    assert model.cfg == CLGoConfig.recommended()


def test_compare_reports_the_validation_figures_of_each_weights_file(tmp_path, capsys):
    import json

    from perception.clgo import compare

    paths = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        m = CLGo(CLGoConfig.recommended())
        opt = torch.optim.Adam(m.parameters())
        checkpoint.save_training(tmp_path / f"ck{seed}.pt", m, opt, torch.optim.lr_scheduler.MultiStepLR(opt, [10]), 0, {})
        paths.append(str(checkpoint.export_weights(tmp_path / f"ck{seed}.pt", tmp_path / f"w{seed}.pt")))
    assert compare.main([*paths, "--frames", "2", "--threads", "1", "--json", str(tmp_path / "c.json")]) == 0
    out = capsys.readouterr().out
    assert "height [cm]" in out and all(p in out for p in paths)
    res = json.loads((tmp_path / "c.json").read_text())["weights"]
    assert set(res) == set(paths) and res[paths[0]] != res[paths[1]]  # different weights, different figures
    assert all(0 <= r["val_s2_precision"] <= 1 and 0 <= r["metric_precision_gt"] <= 100 for r in res.values())
    assert compare.main([paths[0], "--frames", "2", "--threads", "1", "--mirror-tta", "--json", str(tmp_path / "m.json")]) == 0
    res = json.loads((tmp_path / "m.json").read_text())["weights"]
    assert set(res) == {paths[0], f"{paths[0]} +mirror"}  # a row with the detector's mirror TTA
    assert res[f"{paths[0]} +mirror"]["val_s2_pts"] == res[paths[0]]["val_s2_pts"]  # the model's own figures
    assert f"{paths[0]} +mirror" in capsys.readouterr().out
    assert compare.main([str(tmp_path / "missing.pt"), "--frames", "1"]) == 2


def test_oracle_ends_cut_a_detected_line_where_it_leaves_the_truth():
    """compare's "F pred oracle ends": a line right to 60 m and 0.2 m per metre off beyond is cut
    where it is 1.5 m off (67.5 m), which turns a failed match into a counted one; a line right all
    along and a line beside no true line are left whole."""
    from perception.clgo.compare import trim_at_reach
    from perception.metrics import evaluate_records

    line = [[1.8, float(y), 0.0] for y in range(3, 101)]
    gt = [{"raw_file": "a.jpg", "cam_height": 1.6, "cam_pitch": 0.0, "laneLines": [line],
           "laneLines_visibility": [[1] * len(line)], "centerLines": [], "centerLines_visibility": []}]
    bent = [[1.8 + max(0.0, y - 60) * 0.2, float(y), 0.0] for y in range(3, 101)]
    lonely = [[-9.0, float(y), 0.0] for y in range(3, 101)]
    pred = [{"raw_file": "a.jpg", "laneLines": [bent, line, lonely], "laneLines_prob": [0.9, 0.9, 0.9],
             "centerLines": [], "centerLines_prob": []}]
    cut = trim_at_reach(gt, pred)[0]["laneLines"]
    assert cut[0][-1][1] == 67.0 and cut[0] == bent[:65]
    assert cut[1] == line and cut[2] == lonely
    assert pred[0]["laneLines"][0] == bent  # the input is left as it was
    one = [{**pred[0], "laneLines": [bent], "laneLines_prob": [0.9]}]
    assert evaluate_records(gt, one, "x")["laneLines"]["precision"] < 0.5
    assert evaluate_records(gt, trim_at_reach(gt, one), "x")["laneLines"]["precision"] > 0.99


def test_near_range_records_cut_both_the_true_and_the_detected_lines():
    """The near-range F's records: true points beyond the range become invisible, detected lanes end
    there, and a detected lane that starts beyond it stays a (scoreable) two-point line."""
    from perception.clgo.compare import clip_records
    from perception.metrics import evaluate_records

    line = [[1.8, float(y), 0.0] for y in range(0, 101, 5)]
    gt = [{"raw_file": "a.jpg", "cam_height": 1.6, "cam_pitch": 0.0, "laneLines": [line],
           "laneLines_visibility": [[1] * len(line)], "centerLines": [], "centerLines_visibility": []}]
    far_off = [[1.8 if y <= 50 else 9.0, float(y), 0.0] for y in range(0, 101, 5)]  # right near, wrong far
    beyond = [[-1.8, float(y), 0.0] for y in range(60, 101, 5)]
    pred = [{"raw_file": "a.jpg", "laneLines": [far_off, beyond], "laneLines_prob": [0.9, 0.1],
             "centerLines": [], "centerLines_prob": []}]
    g, p = clip_records(gt, pred, 50.0)
    assert all(pt[1] <= 50 for pt in p[0]["laneLines"][0]) and len(p[0]["laneLines"][1]) == 2
    assert g[0]["laneLines_visibility"][0] == [1 if pt[1] <= 50 else 0 for pt in line]
    assert gt[0]["laneLines_visibility"][0] == [1] * len(line)  # the inputs are left as they were
    full = evaluate_records(gt, pred, "full")["laneLines"]["f_score"]
    near = evaluate_records(g, p, "near")["laneLines"]["f_score"]
    assert full < 0.5 < near  # the far field's error fails the full match and not the near one


def test_kl_bound_loss_is_zero_at_the_target_and_keeps_its_gradient_when_saturated(batch):
    """The KL bound loss: 0 for bounds equal to their targets; on a saturated head (logit 8) with a
    short-lane target its gradient on the logit stays ~(t - target), where the L1's has vanished."""
    from perception.clgo.model import BOUND_MAX

    out = perfect_output(batch)
    t = batch["bounds"].clamp(0.01, 1.0)
    batch = {**batch, "bounds": t}
    out.bound_logits = torch.logit(t / BOUND_MAX)
    out.bounds = t.clone()
    crit = {k: SetCriterion(CLGoConfig().intrinsics, bound_loss=k) for k in ("l1", "kl")}
    idx = crit["kl"].matcher(out, batch)
    assert float(crit["kl"].lane_losses(out, batch, idx)["bnd"]) < 1e-5
    grads = {}
    for k, c in crit.items():
        z = torch.full_like(out.bound_logits, 8.0, requires_grad=True)
        sat = LaneOutput(out.logits, out.x_coef, out.z_coef, torch.sigmoid(z) * BOUND_MAX, bound_logits=z)
        c.lane_losses(sat, batch, idx)["bnd"].backward()
        grads[k] = z.grad.abs().sum()
    assert grads["kl"] > 100 * grads["l1"]
    with pytest.raises(ValueError, match="bound_loss must be one of"):
        SetCriterion(CLGoConfig().intrinsics, bound_loss="l2")


def test_reach_bound_target_ends_a_line_where_it_leaves_the_truth_by_the_metrics_limit(batch):
    """``bound_target="reach"``: a perfect line keeps its visible end as the target (loss 0 at it);
    a line bent away from the truth beyond 40 m is asked to end where it is 1.5 m off, so its
    visible-end bounds now cost and bounds at that point cost nothing."""
    from perception.clgo.losses import reach
    from perception.clgo.model import BOUND_MAX, X_SCALE, lane_points

    y = torch.tensor([3.0, 5, 10, 15, 20, 30, 40, 50, 65, 80, 100])
    d = torch.tensor([[0.1, 0.1, 0.2, 0.3, 0.4, 0.5, 0.8, 1.0, 2.0, 3.0, 4.0], [0.1] * 11, [2.0] * 11])
    valid = torch.ones_like(d, dtype=torch.bool)
    r = reach(d, valid, y)
    assert r[0] == pytest.approx(57.5) and torch.isinf(r[1]) and r[2] == pytest.approx(10.0)
    valid[0, 8:] = False  # the error beyond the true line's end does not count
    assert torch.isinf(reach(d, valid, y)[0])

    crit = SetCriterion(CLGoConfig().intrinsics, bound_target="reach")
    out = perfect_output(batch)
    t = batch["bounds"].clamp(0.01, 1.0)
    batch = {**batch, "bounds": t}
    out.bound_logits, out.bounds = torch.logit(t / BOUND_MAX), t.clone()
    idx = crit.matcher(out, batch)
    assert float(crit.lane_losses(out, batch, idx)["bnd"]) < 1e-5
    b, q = 0, int(idx[0][0][0])
    g = int(idx[0][1][0])
    yy = batch["y"].reshape(-1)
    far = yy > 40.0
    assert batch["valid"][b, g, far].any(), "the test lane should be visible beyond 40 m"
    # bend the query's line away from the truth: X grows by 0.1 m per metre beyond 40 m
    y_n = yy / 100.0
    bend = torch.where(far, (yy - 40.0) * 0.1, torch.zeros_like(yy)) / X_SCALE
    powers = torch.stack([y_n ** k for k in range(4)], -1)
    extra = torch.linalg.lstsq(powers, bend[:, None]).solution[:, 0]
    out.x_coef[b, q] = out.x_coef[b, q] + extra
    assert float(crit.lane_losses(out, batch, idx)["bnd"]) > 1e-3
    X, Z = lane_points(out, batch["y"])
    dist = torch.hypot(X[b, q] - batch["xz"][b, g, :, 0], Z[b, q] - batch["xz"][b, g, :, 1])
    end = float(reach(dist[None], batch["valid"][b, g][None], yy)[0]) / 100.0
    assert end < float(t[b, g, 1])
    new_t = torch.tensor([float(t[b, g, 0]), end])
    out.bound_logits[b, q], out.bounds[b, q] = torch.logit(new_t / BOUND_MAX), new_t
    assert float(crit.lane_losses(out, batch, idx)["bnd"]) < 1e-5
    with pytest.raises(ValueError, match="bound_target must be one of"):
        SetCriterion(CLGoConfig().intrinsics, bound_target="end")


def test_lane_end_targets_are_reachable_by_the_bounds_head():
    """A fully visible lane (the truth runs 125 m ahead) asks for an end the head can output; a lane
    hidden beyond a crest at 50 m asks for 50 m. (An unreachable 1.25 saturated the head's sigmoid
    and every predicted lane ended at 104 m: overlong lanes fail the metric's precision test.)"""
    from perception.clgo.data import FAR_END_M, lane_targets
    from perception.clgo.model import BOUND_MAX, Y_SCALE

    y = np.arange(3.0, 125.5, 0.5)
    lane = np.stack([np.full_like(y, 1.8), y, np.zeros_like(y)], -1)
    crest = (y <= 50.0).astype(np.uint8)
    _, _, bounds, mask = lane_targets([lane, lane * [-1, 1, 1]], [np.ones_like(y), crest])
    assert mask[:2].all()
    ends = sorted(bounds[:2, 1] * 100)
    assert ends == pytest.approx([50.0, FAR_END_M])
    # inside the head's output range and short of its saturation (a sigmoid of 0.98: a logit of 3.9)
    assert bounds.max() * 100 / Y_SCALE < 0.98 * BOUND_MAX


def test_plot_log_table_quotes_the_validation_rows_of_a_resumed_run(tmp_path):
    """--table prints one row per validation step of a run's log (a resumed run's repeated steps
    once, the last written), with its stage's columns only."""
    from perception.clgo.plot_log import table

    log = tmp_path / "s2" / "log.csv"
    log.parent.mkdir()
    head = "step,stage,frames,loss,s2_pts,val_err_h_m,val_err_phi_deg,val_s2_pts,val_s2_end_m\n"
    rows = ["10,2,160,5.0,0.4,,,,", "20,2,320,4.0,0.3,0.9,0.9,0.31,9.5", "20,2,320,4.0,0.3,0.9,0.9,0.30,9.0",
            "30,2,480,3.0,0.3,0.9,0.9,0.29,8.25"]
    log.write_text(head + "\n".join(rows) + "\n")
    lines = table(log).splitlines()
    assert lines[2] == "| frames | s2 lanes gt [m] | s2 far end [m] |"
    assert lines[4:] == ["| 320 | 0.300 | 9.000 |", "| 480 | 0.290 | 8.250 |"]


def test_ipm_dither_is_zero_mean_per_frame_and_repeatable():
    """The IPM dither: off by default; on, it changes the lanes of a frame the same way on every
    call (drawn from the frame's index, not from call order), frames differ, and bad values are
    refused."""
    from perception.clgo.detector import CLGoDetector
    from perception.types import FrameInput, Pose

    img = render_sample("balanced", "test", 0, 0).image
    pose = Pose(1.55, 0.035)
    plain = CLGoDetector(runtime="torch")
    dith = CLGoDetector(runtime="torch", ipm_dither_pitch_deg=0.3, ipm_dither_height_m=0.05)
    ref = plain.detect(FrameInput(img, index=4), pose)
    a = dith.detect(FrameInput(img, index=4), pose)
    dith.detect(FrameInput(img, index=5), pose)  # another frame between two calls on frame 4
    b = dith.detect(FrameInput(img, index=4), pose)
    c = dith.detect(FrameInput(img, index=5), pose)
    assert [np.array_equal(x.points, y.points) for x, y in zip(a, b)] == [True] * len(a)
    assert not all(np.array_equal(x.points, y.points) for x, y in zip(a, ref))
    assert not all(np.array_equal(x.points, y.points) for x, y in zip(a, c))
    with pytest.raises(ValueError, match="must be >= 0"):
        CLGoDetector(runtime="torch", ipm_dither_pitch_deg=-0.1)


def test_shifted_targets_are_where_the_shifted_top_view_shows_the_lanes():
    """Stage 2's lateral-shift augmentation: on a hill frame, every shifted target point P' seen in
    the shifted top view lands on the image pixel of its original point P (so targets and view
    agree off flat ground too); lanes pushed out of the top view drop out, the matcher's lanes-first
    order kept."""
    from clgo_env import geometry
    from perception.clgo.data import collate, frame_to_sample
    from perception.clgo.train import shifted_targets

    frame = render_sample("hills", "test", 3, 0)
    batch = collate([frame_to_sample(frame)])
    assert batch["xz"][..., 1][batch["valid"]].abs().max() > 0.5  # the hill lifts the lanes
    K = geometry.Intrinsics.apollo(*frame.image.shape[:2])
    h, phi = float(batch["h"][0]), float(batch["phi"][0])
    H = geometry.homography_ground_to_image(np.float64(h), np.float64(phi), K)
    dx = 0.7
    out = shifted_targets(batch, torch.tensor([dx]))
    assert torch.equal(out["lane_mask"], batch["lane_mask"])  # 0.7 m drops no lane here
    Y = batch["y"].double()
    for lane in range(int(batch["lane_mask"][0].sum())):
        v = out["valid"][0, lane]
        P = torch.stack([batch["xz"][0, lane, :, 0].double(), Y, batch["xz"][0, lane, :, 1].double()], -1)[v].numpy()
        Q = torch.stack([out["xz"][0, lane, :, 0].double(), Y, out["xz"][0, lane, :, 1].double()], -1)[v].numpy()
        seen, _ = geometry.project(P, h, phi, K)
        g = geometry.flat_ground(Q, h, phi)  # where the plain top view would show P'
        shown = geometry.apply_homography(H, g + np.array([dx, 0.0]))  # what the shifted view shows there
        np.testing.assert_allclose(shown, seen, atol=1e-3)
        assert not np.allclose(Q[:, 0], P[:, 0] - dx, atol=1e-3)  # not a plain shift: Z matters
    far = shifted_targets(batch, torch.tensor([9.5]))
    n = int(far["lane_mask"][0].sum())
    assert 0 < n < int(batch["lane_mask"][0].sum())
    assert far["lane_mask"][0, :n].all() and not far["lane_mask"][0, n:].any()
    assert (far["xz"][0, :n, :, 0][far["valid"][0, :n]].abs() <= 10).all()
    assert far["valid"][0, :n].any(-1).all()


def test_ghost_cost_falls_on_a_confident_false_line_in_the_ego_corridor_only(batch):
    """A query that is no true line, drawn through the ego corridor with p ~ 1, pays the ghost
    cost; the same query made unconfident, or moved out of the corridor, does not."""
    from perception.clgo.model import X_SCALE

    crit = SetCriterion(CLGoConfig().intrinsics)
    out = perfect_output(batch)
    b = 0
    n = int(batch["lane_mask"][b].sum())
    ghost = n  # the first query without a true lane
    true_x = batch["xz"][b, :n, 1:6, 0].mean(-1)
    xs = torch.linspace(-1.25, 1.25, 51)
    clearance = (xs[:, None] - true_x[None]).abs().amin(-1)
    x0 = float(xs[int(clearance.argmax())])
    assert float(clearance.max()) > 0.6, "the test frame should leave room for a ghost in the corridor"

    def ghost_cost(x: float, logit: float) -> float:
        out.logits[b, ghost] = torch.tensor([-logit, logit])
        out.x_coef[b, ghost] = torch.tensor([x / X_SCALE, 0.0, 0.0, 0.0])  # a straight line at X = x
        return float(crit.stage2(out, batch)["ghost"])

    assert ghost_cost(x0, 10.0) > 5.0
    assert crit.lane_metrics(out, batch)["ghosts"] == pytest.approx(0.5)  # one ghost over two frames
    assert ghost_cost(x0, -10.0) < 1e-3
    assert ghost_cost(3.0 if x0 < 0 else -3.0, 10.0) < 1e-3


def test_near_field_cost_counts_the_ego_lines_near_samples_only(batch):
    """``--weights near=W``: a perfect output costs nothing; moving a line near the car by 0.2 m
    costs 0.2 m over the matched lines; moving a line far to the side costs nothing (the points term
    sees both)."""
    from perception.clgo.losses import EGO_LINE_M, NEAR_Y_MAX_M
    from perception.clgo.model import X_SCALE

    crit = SetCriterion(CLGoConfig().intrinsics)
    out = perfect_output(batch)
    assert float(crit.stage2(out, batch)["near"]) < 1e-5
    n_lanes = int(batch["lane_mask"].sum())
    x10 = batch["xz"][..., list(batch["y"]).index(10.0), 0]
    real = batch["lane_mask"] & batch["valid"][..., :5].any(-1)
    ego = [(int(b), int(i)) for b, i in zip(*torch.nonzero(real & (x10.abs() < EGO_LINE_M), as_tuple=True))]
    side = [(int(b), int(i)) for b, i in zip(*torch.nonzero(real & (x10.abs() > EGO_LINE_M + 0.5), as_tuple=True))]
    assert ego and side, "the test frames should hold lines near the car and far to its side"

    def moved(b: int, i: int, dx: float) -> dict:
        o = perfect_output(batch)
        o.x_coef[b, i, 0] += dx / X_SCALE  # the whole line moved sideways
        return crit.stage2(o, batch)

    near = moved(*ego[0], 0.2)
    assert float(near["near"]) == pytest.approx(0.2 / n_lanes, rel=1e-3)
    assert float(moved(*side[0], 0.2)["near"]) < 1e-5
    assert float(moved(*side[0], 0.2)["pts"]) > 1e-3
    assert (batch["y"] <= NEAR_Y_MAX_M).sum() >= 3


def test_missed_ego_line_cost_falls_on_an_ego_line_made_unconfident_only(batch):
    """``--weights miss=W``: a perfect output costs nothing; the query of a line near the car made
    unconfident pays -log(p); the same done to a line far to the side pays nothing here (the
    classification term sees both)."""
    from perception.clgo.losses import EGO_LINE_M

    crit = SetCriterion(CLGoConfig().intrinsics)
    assert float(crit.stage2(perfect_output(batch), batch)["miss"]) < 1e-3
    x10 = batch["xz"][..., list(batch["y"]).index(10.0), 0]
    real = batch["lane_mask"] & batch["valid"][..., :5].any(-1)
    ego = [(int(b), int(i)) for b, i in zip(*torch.nonzero(real & (x10.abs() < EGO_LINE_M), as_tuple=True))]
    side = [(int(b), int(i)) for b, i in zip(*torch.nonzero(real & (x10.abs() > EGO_LINE_M + 0.5), as_tuple=True))]
    assert ego and side, "the test frames should hold lines near the car and far to its side"

    def lost(b: int, i: int) -> dict:
        o = perfect_output(batch)
        o.logits[b, i] = torch.tensor([2.0, -2.0])  # p(lane) = sigmoid(-4)
        return crit.stage2(o, batch)

    B = batch["xz"].shape[0]
    expected = float(-torch.log_softmax(torch.tensor([2.0, -2.0]), -1)[1]) / B
    assert float(lost(*ego[0])["miss"]) == pytest.approx(expected, rel=1e-2)
    assert float(lost(*side[0])["miss"]) < 1e-3
    assert float(lost(*side[0])["cls"]) > float(crit.stage2(perfect_output(batch), batch)["cls"])


def test_recorded_states_place_training_views_where_the_car_was(tmp_path):
    """perception.clgo.states: rows from episode traces (frames past the lane's edge left out), a
    file round trip, and a training view rendered at a drawn state (mirrored or not)."""
    import json

    from clgo_env.dataset.sampling import render_view, sample_scene
    from perception.clgo import states

    ep = tmp_path / "run" / "episodes"
    ep.mkdir(parents=True)
    trace = {"offset": [0.3, -1.2, 2.5], "heading": [0.02, -0.05, 0.3], "height_true": [1.5, 1.55, 1.5],
             "pitch_true": [0.01, -0.015, 0.02]}
    (ep / "a.json").write_text(json.dumps({"trace": trace}))
    rows = states.collect([tmp_path / "run"])
    assert rows.shape == (2, 4) and np.allclose(rows[:, 0], [0.3, -1.2])
    states.save(rows, tmp_path / "s.npz")
    rows = states.load(tmp_path / "s.npz")
    rng = np.random.default_rng(3)
    st = states.draw(rows, rng)
    assert abs(st.offset_m) in (pytest.approx(0.3), pytest.approx(1.2))
    scene = sample_scene(np.random.default_rng(0), "bends")
    f = render_view(scene, np.random.default_rng(1), state=st)
    assert f.cam_height == pytest.approx(st.height_m) and f.cam_pitch == pytest.approx(st.pitch_rad)
    (ep / "a.json").write_text(json.dumps({"trace": {"offset": [0.1]}}))
    with pytest.raises(ValueError, match="no episode with a heading trace"):
        states.collect([tmp_path / "run"])


def test_a_shipped_checkpoint_is_named_by_its_file_name(tmp_path, monkeypatch):
    """``--detector-arg weights=clgo_bends.pt`` finds the checkpoint shipped beside the default
    from any working directory; a path that exists is taken as given, an unknown name is left for
    the loader to name in its error."""
    from pathlib import Path

    from perception.clgo.lanes import DEFAULT_WEIGHTS, weights_path

    monkeypatch.chdir(tmp_path)
    assert weights_path(None) == DEFAULT_WEIGHTS and weights_path("") == DEFAULT_WEIGHTS
    assert weights_path("clgo_bends.pt") == DEFAULT_WEIGHTS.parent / "clgo_bends.pt"
    assert weights_path("clgo_bends.pt").is_file()
    (tmp_path / "clgo_bends.pt").write_bytes(b"mine")
    assert weights_path("clgo_bends.pt") == Path("clgo_bends.pt")  # the file here, not the shipped one
    assert weights_path("nothing.pt") == Path("nothing.pt")
    with pytest.raises(FileNotFoundError, match="nothing.pt"):
        checkpoint.load_model(weights_path("nothing.pt"))


def test_the_near_grid_supervises_the_lanes_where_the_agents_read_them():
    """On the paper's Y grid a lane line first seen at 5-8 m has no target before 10 m (the stretch
    the agents' centre at 8 m comes from); the near grid (``--y-grid near``) gives it a target at
    8 m, the true line's X; a batch refuses samples on two grids."""
    from perception.centreline import x_along
    from perception.clgo.data import NEAR_Y_STEPS, Y_STEPS, collate, frame_to_sample

    frame = render_sample("bends", "test", 0, 1)
    paper, near = frame_to_sample(frame, Y_STEPS), frame_to_sample(frame, NEAR_Y_STEPS)

    def target(sample, grid, x15):  # the target line whose X at 15 m is x15: its first valid Y, X at 8 m
        k15 = grid.index(15.0)
        k = min(range(int(sample["lane_mask"].sum())), key=lambda k: abs(float(sample["xz"][k, k15, 0]) - x15))
        v = sample["valid"][k].numpy()
        k8 = grid.index(8.0) if 8.0 in grid else None
        return grid[int(np.flatnonzero(v)[0])], (float(sample["xz"][k, k8, 0]) if k8 is not None and v[k8] else None)

    seen = [np.asarray(l, float)[np.asarray(v) > 0] for l, v in zip(frame.lane_lines, frame.lane_visibility)]
    late = [p for p in seen if len(p) >= 2 and 5.0 < p[0, 1] < 8.0 and abs(float(x_along(p, 15.0))) < 10]
    assert late, "a line first seen between 5 and 8 m"
    for p in late:
        x15 = float(x_along(p, 15.0))
        assert target(paper, Y_STEPS, x15)[0] >= 10.0
        first, x8 = target(near, NEAR_Y_STEPS, x15)
        assert first < 9.0 and x8 == pytest.approx(float(x_along(p, 8.0)), abs=1e-3)
    assert collate([near, near])["y"].tolist() == list(NEAR_Y_STEPS)
    with pytest.raises(ValueError, match="Y grids"):
        collate([paper, near])


def _stage2_on_the_near_grid():
    """An untrained model's stage-2 output on one balanced frame, with its targets on the near grid
    (seeded, so that a failure reproduces)."""
    from perception.clgo.data import NEAR_Y_STEPS

    torch.manual_seed(0)
    cfg = CLGoConfig()
    model = CLGo(cfg).eval()
    batch = collate([frame_to_sample(render_sample("balanced", "test", 0, 0), NEAR_Y_STEPS)])
    with torch.no_grad():
        out = model.stage2_from(batch["image"].float() / 255.0, None, batch["h"], batch["phi"])[0]
    return cfg, batch, out


def test_on_the_paper_points_grid_the_near_samples_count_in_the_near_cost_only():
    """``points_grid="paper"`` (``--points-grid paper``): with the near grid's targets, an error only
    at the extra samples (6-9, 12.5 m) leaves the points term as it is and moves the near-field cost;
    with ``"all"`` the points term sees it too."""
    cfg, batch, out = _stage2_on_the_near_grid()
    extra = ~torch.isin(batch["y"], torch.tensor(Y_STEPS_PAPER))
    crit = {g: SetCriterion(cfg.intrinsics, points_grid=g) for g in ("all", "paper")}
    idx = crit["all"].matcher(out, batch)

    def terms(g, shift):
        t = dict(batch)
        t["xz"] = batch["xz"].clone()
        t["xz"][..., extra, 0] += shift
        return crit[g].lane_losses(out, t, idx)

    # a shift far larger than the untrained model's errors, so that no sample's |error| can shrink
    assert terms("paper", 50.0)["pts"] == pytest.approx(float(terms("paper", 0.0)["pts"]), abs=1e-6)
    assert terms("paper", 50.0)["near"] > terms("paper", 0.0)["near"]
    assert terms("all", 50.0)["pts"] > terms("all", 0.0)["pts"] + 1.0
    with pytest.raises(ValueError, match="points_grid"):
        SetCriterion(cfg.intrinsics, points_grid="near")


def test_on_the_depth_points_grid_a_sample_weighs_the_depth_it_stands_for():
    """``points_grid="depth"`` (``--points-grid depth``): the points term weighs a line's samples as
    the metric's evenly spaced ones do, whatever the grid: an error of 1 m on the far half (50-100 m)
    of a fully visible line costs more than the same error over 3-20 m, where the paper's grid
    (5 of its 11 samples within 3-20 m, 4 from 50 m) weighs them the other way; a uniform error
    costs its size on every grid."""
    from perception.clgo.losses import depth_weights
    from perception.clgo.model import lane_points

    w = depth_weights(torch.tensor(Y_STEPS_PAPER))
    assert float(w.sum()) == pytest.approx(Y_STEPS_PAPER[-1] - Y_STEPS_PAPER[0])
    assert w.tolist()[:3] == pytest.approx([1.0, 3.5, 5.0])
    cfg, batch, out = _stage2_on_the_near_grid()
    crit = {g: SetCriterion(cfg.intrinsics, points_grid=g) for g in ("paper", "depth")}
    idx = crit["depth"].matcher(out, batch)
    # the model's own lines as targets (a perfect fit), every sample visible: only the shift errs
    X, Z = lane_points(out, batch["y"])
    b, q, g = SetCriterion._gather(idx)
    t = dict(batch)
    t["valid"] = torch.ones_like(batch["valid"])
    y = batch["y"].reshape(-1)

    def pts(grid, where):
        t["xz"] = batch["xz"].clone()
        t["xz"][b, g, :, 0], t["xz"][b, g, :, 1] = X[b, q] + where.float(), Z[b, q]
        return float(crit[grid].lane_losses(out, t, idx)["pts"])

    near, far = (y >= 3) & (y <= 20), y >= 50
    assert pts("depth", far) > pts("depth", near)
    assert pts("paper", far) < pts("paper", near)
    assert pts("depth", torch.ones_like(y, dtype=torch.bool)) == pytest.approx(1.0, abs=1e-4)


def test_the_training_cli_refuses_an_unknown_y_grid_or_points_grid(capsys):
    from perception.clgo.train import parse_args

    for flag, bad in (("--y-grid", "far"), ("--points-grid", "near")):
        with pytest.raises(SystemExit) as e:
            parse_args(["--out", "runs/x", flag, bad])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert f"{flag} must be one of" in err and repr(bad) in err


def test_soup_averages_runs_into_loadable_weights(tmp_path):
    """The soup is the share-weighted mean of each parameter, frozen (equal) parameters come out
    unchanged, and it loads as shipped weights; inputs of another config are refused by name."""
    from perception.clgo import soup

    torch.manual_seed(0)
    a, b = CLGo(), CLGo()
    b.stage1.load_state_dict(a.stage1.state_dict())  # a frozen stage: the same in both runs
    paths = []
    for name, m in (("a", a), ("b", b)):
        opt = torch.optim.Adam(m.parameters())
        checkpoint.save_training(tmp_path / f"{name}.pt", m, opt, torch.optim.lr_scheduler.MultiStepLR(opt, [1]), 0, {})
        paths.append(tmp_path / f"{name}.pt")
    out = tmp_path / "soup.pt"
    assert soup.main([str(p) for p in paths] + ["--out", str(out), "--shares", "1,3"]) == 0
    m = checkpoint.load_model(out)
    k = next(k for k, v in m.state_dict().items() if k.startswith("stage2.") and v.is_floating_point() and v.numel() > 10)
    want = 0.25 * a.state_dict()[k] + 0.75 * b.state_dict()[k]
    assert torch.allclose(m.state_dict()[k], want.half().float())
    assert not torch.allclose(m.state_dict()[k], a.state_dict()[k].half().float())
    s1 = next(k for k, v in m.state_dict().items() if k.startswith("stage1.") and v.is_floating_point() and v.numel() > 10)
    assert torch.equal(m.state_dict()[s1], a.state_dict()[s1].half().float())

    other = CLGo(CLGoConfig(head="fc"))
    opt = torch.optim.Adam(other.parameters())
    checkpoint.save_training(tmp_path / "fc.pt", other, opt, torch.optim.lr_scheduler.MultiStepLR(opt, [1]), 0, {})
    with pytest.raises(ValueError, match="another CLGo config.*head"):
        soup.average([paths[0], tmp_path / "fc.pt"])
    with pytest.raises(ValueError, match="2 shares for 3"):
        soup.parse_shares("1,2", 3)
    assert soup.main([str(paths[0]), str(tmp_path / "missing.pt"), "--out", str(out)]) == 2  # a one-line error


def test_weights_say_whether_the_detector_runs_them_with_mirror_tta(tmp_path):
    """``soup --mirror-tta on`` (one input: a copy) marks weights to be run with the mirror TTA:
    the detector then runs it unless told otherwise; unmarked weights run without; the mark is
    no part of the network (marked and unmarked weights average together)."""
    from perception.clgo import soup
    from perception.detector import create

    m = CLGo()
    opt = torch.optim.Adam(m.parameters())
    checkpoint.save_training(tmp_path / "a.pt", m, opt, torch.optim.lr_scheduler.MultiStepLR(opt, [1]), 0, {})
    assert soup.main([str(tmp_path / "a.pt"), "--out", str(tmp_path / "on.pt"), "--mirror-tta", "on"]) == 0
    assert checkpoint.load_model(tmp_path / "on.pt").cfg.mirror_tta
    assert torch.equal(checkpoint.load_model(tmp_path / "on.pt").state_dict()["stage2.lanes.reg.4.weight"],
                       m.state_dict()["stage2.lanes.reg.4.weight"].half().float())
    for runtime in ("torch", "auto"):
        assert create("clgo", weights=str(tmp_path / "on.pt"), runtime=runtime).mirror_tta
        assert not create("clgo", weights=str(tmp_path / "on.pt"), runtime=runtime, mirror_tta=False).mirror_tta
        assert not create("clgo", weights=str(tmp_path / "a.pt"), runtime=runtime).mirror_tta
    both = soup.average([tmp_path / "on.pt", tmp_path / "a.pt"])
    assert both["config"]["mirror_tta"] and not soup.average([tmp_path / "a.pt", tmp_path / "on.pt"])["config"]["mirror_tta"]


def test_a_bend_line_ends_where_it_leaves_the_top_view_not_where_the_camera_stops_seeing_it():
    """A line of a 150 m bend 1.8 m right of the camera curves out of |X| <= 10 m at about 50 m while
    the camera sees it to 100 m: its far bound is the crossing (beyond it the metric ignores the
    line and the top view shows nothing of it); an outer line that enters the range at 20 m starts there."""
    from perception.clgo.data import lane_targets

    y = np.arange(1.0, 100.5, 0.5)
    bend = np.stack([1.8 + y ** 2 / 300, y, np.zeros_like(y)], -1)  # |X| = 10 at y = sqrt(8.2 * 300)
    entering = np.stack([-12.0 + 0.1 * y, y, np.zeros_like(y)], -1)  # |X| = 10 at y = 20
    _, valid, bounds, mask = lane_targets([bend, entering], [np.ones_like(y)] * 2)
    assert mask[:2].all()
    by_start = sorted(bounds[:2] * 100, key=lambda b: b[0])
    assert by_start[0] == pytest.approx([1.0, math.sqrt(8.2 * 300)], abs=0.05)
    assert by_start[1] == pytest.approx([20.0, 100.0], abs=0.05)


def test_a_mirrored_view_is_the_scene_seen_from_its_other_side():
    """``--mirror-p``: the image flips about the principal point's column (a plain ``[:, ::-1]`` is
    one pixel off, 1.6 cm at 8 m, the size of the biases mirroring is meant to remove), each line's
    X flips sign, the pose stays; in the training stream a share of 1 mirrors every view and a share
    of 0 draws the stream it always drew."""
    from clgo_env import geometry
    from perception.clgo.data import SceneStream, mirror

    frame = render_sample("curves", "test", 0, 3)
    m = mirror(frame)
    h, w = frame.image.shape[:2]
    two_cx = int(round(2 * geometry.Intrinsics.apollo(h, w).cx))
    np.testing.assert_array_equal(m.image[:, 1:], frame.image[:, two_cx - 1:two_cx - w:-1])
    assert not np.array_equal(m.image, frame.image[:, ::-1])
    for a, b in zip(frame.lane_lines, m.lane_lines):
        np.testing.assert_allclose(b, np.asarray(a) * [-1, 1, 1])
    assert (m.cam_height, m.cam_pitch) == (frame.cam_height, frame.cam_pitch)
    # the lines still lie on the painted marks: the same pixels, seen from the other side
    K = geometry.Intrinsics.apollo(h, w)
    for a, b in zip(frame.lane_lines, m.lane_lines):
        uv, _ = geometry.project(np.asarray(a, float), frame.cam_height, frame.cam_pitch, K)
        uv_m, _ = geometry.project(np.asarray(b, float), m.cam_height, m.cam_pitch, K)
        np.testing.assert_allclose(uv_m[:, 0], 2 * K.cx - uv[:, 0], atol=1e-6)

    kw = dict(seed=3, batch=2, views=1, mix=(("curves", 1.0),))
    plain, mirrored = SceneStream(**kw).local_batch(0), SceneStream(**kw, mirror_p=1.0).local_batch(0)
    again = SceneStream(**kw, mirror_p=0.0).local_batch(0)
    np.testing.assert_array_equal(plain["image"].numpy(), again["image"].numpy())
    np.testing.assert_allclose(mirrored["xz"][..., 0].numpy(), -plain["xz"][..., 0].numpy())
    np.testing.assert_array_equal(mirrored["valid"].numpy(), plain["valid"].numpy())
    assert not np.array_equal(mirrored["image"].numpy(), plain["image"].numpy())


def test_training_roads_can_draw_their_lane_width_from_a_range():
    """``--lane-width-m LOW,HIGH``: every training road's lane width uniform in the range, in place
    of the common splits' 3.6 +- 0.08 m (a stage 2 trained on those reads a 3.25 m lane as 3.56);
    without it the split's own widths, the same roads as before; a bad range is refused by name."""
    from clgo_env.dataset import frame_rng, sample_road
    from perception.clgo.data import SceneStream
    from perception.clgo.train import parse_args

    widths = [sample_road(frame_rng("curves", "train", 0, i), "curves", (3.0, 3.4)).lane_width_m for i in range(30)]
    assert min(widths) >= 3.0 and max(widths) <= 3.4 and np.std(widths) > 0.05
    own = [sample_road(frame_rng("curves", "train", 0, i), "curves").lane_width_m for i in range(30)]
    assert min(own) > 3.3 and own == [sample_road(frame_rng("curves", "train", 0, i), "curves", None).lane_width_m
                                      for i in range(30)]
    stream = SceneStream(seed=1, batch=2, views=1, mix=(("balanced", 1.0),), lane_width_m=(3.1, 3.2))
    stream.local_batch(0)
    assert all(3.1 <= s.road.config.lane_width_m <= 3.2 for s in stream._scenes[1])
    assert parse_args(["--lane-width-m", "3.0,3.9"]).lane_widths() == (3.0, 3.9)
    for bad in ("3.9,3.0", "2.0,3.0", "wide"):
        with pytest.raises(SystemExit):
            parse_args(["--lane-width-m", bad])

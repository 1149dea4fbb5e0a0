"""Training contract: every method steps on 64×64 inputs, EMA rule, loss formula, resume, augmentation."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from app.errors import SegmentationError, WeightsError
from app.segmentation import augment as aug
from app.segmentation import training
from app.segmentation.losses import bce_loss, combined_loss, consistency_mse, detection_loss, focal_loss
from app.segmentation.model import build_model
from app.segmentation.training import (
    Method,
    TrainConfig,
    TrainData,
    Trainer,
    ema_update,
    frame_dice,
    param_checksum,
    train_method,
)


def synthetic(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Dark ellipses on speckle, 70×70 uint8, and their masks."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:70, :70]
    frames = np.zeros((n, 70, 70), np.uint8)
    masks = np.zeros((n, 70, 70), np.uint8)
    for i in range(n):
        cx, cy, r = rng.uniform(20, 50), rng.uniform(20, 50), rng.uniform(5, 10)
        inside = ((xx - cx) / r) ** 2 + ((yy - cy) / (0.8 * r)) ** 2 < 1
        img = rng.normal(120, 30, (70, 70))
        img[inside] = rng.normal(20, 10, int(inside.sum()))
        frames[i] = np.clip(img, 0, 255)
        masks[i] = inside
    return frames, masks


@pytest.fixture(scope="module")
def data() -> TrainData:
    lf, lm = synthetic(12, 0)
    uf, _ = synthetic(12, 1)
    vf, vm = synthetic(6, 2)
    return TrainData(lf, lm, uf, vf, vm)


def tiny(method: Method, budget: int = 2, **kw) -> TrainConfig:
    return TrainConfig(method, budget, batch_size=2, unlabeled_batch_size=2, eval_every=0, **kw)


@pytest.mark.parametrize("method", list(Method))
def test_every_method_steps_and_changes_the_weights(method, data, tmp_path):
    torch.set_num_threads(1)
    trainer = Trainer(tiny(method), data, tmp_path, progress=False)
    before = param_checksum(trainer.student)
    terms = trainer.step()
    assert math.isfinite(terms["loss"]) and terms["loss"] > 0
    assert param_checksum(trainer.student) != before
    if method.semi:
        assert math.isfinite(terms["semi"]) and terms["semi"] >= 0
    for p in trainer.student.parameters():
        assert p.grad is None or torch.isfinite(p.grad).all()


def test_run_writes_logs_weights_and_two_roles_for_mean_teacher(data, tmp_path):
    result, sup = train_method(
        Method.MEAN_TEACHER, data, tmp_path, budget_iters=2, sup_budget_iters=2, progress=False,
        config_overrides={"batch_size": 2, "unlabeled_batch_size": 2, "eval_every": 0},
    )  # fmt: skip
    assert sup is not None and (tmp_path / "supervised" / "final.safetensors").is_file()
    assert set(result.models) == {"teacher", "student"}
    assert result.primary in ("teacher", "student")
    out = tmp_path / "mean_teacher"
    for name in ("train_log.csv", "eval_log.csv", "checkpoint.pt", "final.safetensors", "summary.json"):
        assert (out / name).is_file(), name
    rows = (out / "train_log.csv").read_text().strip().splitlines()
    assert rows[0].startswith("iteration,method") and len(rows) == 3


@pytest.mark.parametrize("native", [True, False])
def test_bf16_autocast_only_where_the_cpu_runs_it_natively(monkeypatch, native, data, tmp_path):
    monkeypatch.setattr(training, "native_bf16", lambda: native)
    trainer = Trainer(tiny(Method.SUPERVISED), data, tmp_path, progress=False)
    assert trainer.autocast is native
    assert trainer.memory_format is (torch.channels_last if native else torch.contiguous_format)
    assert Trainer(tiny(Method.SUPERVISED, bf16=False), data, tmp_path / "off", progress=False).autocast is False
    result = trainer.run(save_final=False)  # trains its two steps under the chosen precision
    assert result.iterations == 2 and result.bf16 is native


def test_semi_method_needs_unlabeled_frames(data, tmp_path):
    empty = TrainData(data.labeled_frames, data.labeled_masks, np.zeros((0, 70, 70), np.uint8))
    with pytest.raises(SegmentationError, match="unlabeled"):
        Trainer(tiny(Method.PI_MODEL), empty, tmp_path, progress=False)


def test_supervised_switches_from_bce_to_focal(data, tmp_path):
    trainer = Trainer(tiny(Method.SUPERVISED, budget=3, switch_iter=1), data, tmp_path, progress=False)
    assert trainer.phase == "bce" and trainer.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)
    trainer.step()
    trainer.step()
    assert trainer.phase == "focal" and trainer.optimizer.param_groups[0]["lr"] == pytest.approx(5e-4)


def test_ema_update_rule():
    torch.manual_seed(0)
    teacher, student = build_model(), build_model()
    t0 = {k: v.clone() for k, v in teacher.state_dict().items()}
    s = student.state_dict()
    ema_update(teacher, student, 0.9)
    for k, v in teacher.state_dict().items():
        if v.is_floating_point():
            assert torch.allclose(v, 0.9 * t0[k] + 0.1 * s[k], atol=1e-6), k
        else:
            assert torch.equal(v, s[k]), k


def test_loss_formula():
    sup, semi = torch.tensor(0.3), torch.tensor(0.05)
    got = combined_loss(sup, semi, n_labeled=240, n_unlabeled=900, lambda1=1.0, lambda2=2.0)
    assert float(got) == pytest.approx((1.0 * 240 * 0.3 + 2.0 * 900 * 0.05) / 1140)
    with pytest.raises(SegmentationError):
        combined_loss(sup, semi, 0, 0, 1.0, 1.0)


def test_bce_focal_and_consistency_values():
    logits = torch.zeros(1, 2, 4, 4)
    logits[:, 1] = 2.0  # p(vein) = sigmoid(2)
    target = torch.ones(1, 4, 4)
    p = torch.sigmoid(torch.tensor(2.0))
    assert float(bce_loss(logits, target)) == pytest.approx(float(-torch.log(p)), rel=1e-5)
    assert float(focal_loss(logits, target)) == pytest.approx(float(-((1 - p) ** 2) * torch.log(p)), rel=1e-5)
    assert float(consistency_mse(logits, torch.zeros(1, 4, 4))) == pytest.approx(float(p**2), rel=1e-5)
    with pytest.raises(SegmentationError):
        bce_loss(logits, torch.ones(1, 3, 3))


def test_detection_loss_charges_the_frame_by_its_highest_logit():
    logits = torch.zeros(2, 2, 8, 8)
    logits[:, 1] = -4.0  # background everywhere ...
    logits[0, 1, 3, 3] = 1.0  # ... but one 1-pixel blob on frame 0: margin 1
    empty = torch.zeros(2, 8, 8)
    want0 = float(torch.nn.functional.softplus(torch.tensor(1.0)))  # -log(1 - sigmoid(1))
    want1 = float(torch.nn.functional.softplus(torch.tensor(-4.0)))
    assert float(detection_loss(logits, empty)) == pytest.approx((want0 + want1) / 2, rel=1e-5)
    # The same blob is right on a frame with a vein there: -log(sigmoid(1)).
    vein = empty.clone()
    vein[:, 3, 3] = 1.0
    got = detection_loss(logits[:1], vein[:1])
    assert float(got) == pytest.approx(float(torch.nn.functional.softplus(torch.tensor(-1.0))), rel=1e-5)
    # A focal loss that averages over 64 pixels barely sees the false blob; this term does.
    assert float(detection_loss(logits[:1], empty[:1])) > 20 * float(focal_loss(logits[:1], empty[:1]))
    # Only the arg-max pixel gets a gradient.
    x = logits[:1].clone().requires_grad_(True)
    detection_loss(x, empty[:1]).backward()
    assert int((x.grad[0, 1] != 0).sum()) == 1 and float(x.grad[0, 1, 3, 3]) > 0
    with pytest.raises(SegmentationError):
        detection_loss(logits, torch.zeros(2, 4, 4))


def test_detect_weight_adds_the_frame_term_to_the_supervised_loss(data, tmp_path):
    torch.set_num_threads(1)
    # Vein-free labeled frames: an untrained network's blobs on them are false detections.
    free = TrainData(data.labeled_frames, np.zeros_like(data.labeled_masks), data.unlabeled_frames)
    losses = {}
    for w in (0.0, 0.5):
        for method in (Method.SUPERVISED, Method.MEAN_TEACHER):
            cfg = tiny(method, detect_weight=w, switch_iter=0)
            losses[w, method] = Trainer(cfg, free, tmp_path / f"{w}{method.value}", progress=False).step()["sup"]
    for method in (Method.SUPERVISED, Method.MEAN_TEACHER):
        # The same first batch and weights: the frame term comes on top of the focal loss.
        assert losses[0.5, method] > losses[0.0, method] + 0.01
    with pytest.raises(ValueError, match="detect_weight"):
        TrainConfig(Method.SUPERVISED, 10, detect_weight=-1.0)
    with pytest.raises(ValueError, match="detect_weight"):
        TrainConfig(Method.SUPERVISED, 10, detect_weight=float("nan"))


def test_detection_loss_per_frame_reduction():
    logits = torch.randn(3, 2, 8, 8)
    target = torch.zeros(3, 8, 8)
    target[1, 2:4, 2:4] = 1.0
    per = detection_loss(logits, target, reduction="none")
    assert per.shape == (3,)
    assert float(per.mean()) == pytest.approx(float(detection_loss(logits, target)), rel=1e-6)
    assert float(per[1]) == pytest.approx(float(detection_loss(logits[1:2], target[1:2])), rel=1e-6)
    with pytest.raises(SegmentationError, match="reduction"):
        detection_loss(logits, target, reduction="sum")


def test_hard_fraction_draws_the_frames_the_network_gets_wrong(data, tmp_path):
    torch.set_num_threads(1)
    cfg = TrainConfig(Method.MEAN_TEACHER, 4, batch_size=4, unlabeled_batch_size=2, eval_every=0, hard_fraction=0.5)
    trainer = Trainer(cfg, data, tmp_path, progress=False)
    assert torch.allclose(trainer.hardness, torch.full((12,), math.log(2.0)))  # nothing seen: all undecided
    trainer.step()
    assert int((trainer.hardness != math.log(2.0)).sum()) >= 2  # the visited frames got their loss
    # One frame far harder than the rest: it fills the hard half of nearly every batch.
    trainer.hardness[:] = 1e-4
    trainer.hardness[7] = 10.0
    draws = [trainer._take_labeled(4) for _ in range(50)]
    assert all(d.numel() == 4 for d in draws)
    assert sum(int((d == 7).any()) for d in draws) >= 45
    # Uniform sampling (the default) never consults the record.
    uniform = Trainer(
        TrainConfig(Method.SUPERVISED, 4, batch_size=4, eval_every=0), data, tmp_path / "u", progress=False
    )
    uniform.hardness[:] = 1e-4
    uniform.hardness[7] = 10.0
    assert sum(int((uniform._take_labeled(4) == 7).any()) for _ in range(12)) <= 6  # 4 epochs of 12: once each
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="hard_fraction"):
            TrainConfig(Method.SUPERVISED, 10, hard_fraction=bad)


def test_resume_with_hard_sampling_takes_the_same_next_step(data, tmp_path):
    torch.set_num_threads(1)
    kw = dict(hard_fraction=0.5)
    a = Trainer(tiny(Method.MEAN_TEACHER, budget=2, checkpoint_every=1, **kw), data, tmp_path / "a", progress=False)
    a.run()
    resumed = Trainer(tiny(Method.MEAN_TEACHER, budget=3, **kw), data, tmp_path / "a", progress=False)
    resumed.run(resume=True)
    straight = Trainer(tiny(Method.MEAN_TEACHER, budget=3, **kw), data, tmp_path / "b", progress=False)
    straight.run()
    assert torch.equal(resumed.hardness, straight.hardness)
    assert param_checksum(resumed.student) == param_checksum(straight.student)


def test_frame_dice_counts_false_positives_and_select_ranks_by_it():
    from app.segmentation.training import _score

    s = {"dice": 0.9, "false_positive_rate": 0.25, "n_vein_frames": 30, "n_vein_free_frames": 10}
    assert frame_dice(s) == pytest.approx((30 * 0.9 + 10 * 0.75) / 40)
    assert frame_dice({**s, "n_vein_free_frames": 0}) == pytest.approx(0.9)
    assert math.isnan(frame_dice({**s, "dice": float("nan")}))
    a = {**s, "dice": 0.92, "false_positive_rate": 0.30}  # more DSC, more false positives
    b = {**s, "dice": 0.90, "false_positive_rate": 0.05}
    assert _score(a, "dice") > _score(b, "dice")
    assert _score(b, "frame_dice") > _score(a, "frame_dice")
    assert _score({}, "frame_dice") == -1.0
    with pytest.raises(ValueError, match="select"):
        TrainConfig(Method.SUPERVISED, 10, select="loss")


def test_validation_keeps_the_frame_dice_best_under_select(data, tmp_path):
    torch.set_num_threads(1)
    trainer = Trainer(tiny(Method.SUPERVISED, select="frame_dice"), data, tmp_path, progress=False)
    trainer.validate()
    score, _, summary = trainer.best["model"]
    assert score == pytest.approx(frame_dice(summary))
    assert summary["n_vein_frames"] == 6 and summary["n_vein_free_frames"] == 0


def test_resume_takes_the_same_next_step(data, tmp_path):
    torch.set_num_threads(1)
    for method in (Method.MEAN_TEACHER, Method.TEMPORAL_ENSEMBLE, Method.SUPERVISED):
        a = Trainer(tiny(method, budget=2, checkpoint_every=1), data, tmp_path / f"a_{method.value}", progress=False)
        a.run()
        resumed = Trainer(tiny(method, budget=3), data, tmp_path / f"a_{method.value}", progress=False)
        resumed.run(resume=True)
        straight = Trainer(tiny(method, budget=3), data, tmp_path / f"b_{method.value}", progress=False)
        straight.run()
        assert resumed.iteration == straight.iteration == 3
        assert param_checksum(resumed.student) == param_checksum(straight.student), method


def test_resume_may_add_an_annealed_tail(data, tmp_path):
    torch.set_num_threads(1)
    a = Trainer(tiny(Method.MEAN_TEACHER, budget=2, checkpoint_every=1), data, tmp_path / "a", progress=False)
    a.run()
    resumed = Trainer(tiny(Method.MEAN_TEACHER, budget=4, anneal_iters=2), data, tmp_path / "a", progress=False)
    resumed.run(resume=True)
    straight = Trainer(tiny(Method.MEAN_TEACHER, budget=4, anneal_iters=2), data, tmp_path / "b", progress=False)
    straight.run()
    assert resumed.optimizer.param_groups[0]["lr"] == straight.optimizer.param_groups[0]["lr"] < 5e-4
    assert param_checksum(resumed.student) == param_checksum(straight.student)


def test_resume_reads_a_checkpoint_from_before_an_option_existed(data, tmp_path):
    a = Trainer(tiny(Method.SUPERVISED, budget=1), data, tmp_path, progress=False)
    a.run()
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    del ckpt["config"]["augment"], ckpt["config"]["anneal_iters"]  # written before they existed
    torch.save(ckpt, tmp_path / "old.pt")
    b = Trainer(tiny(Method.SUPERVISED, budget=2), data, tmp_path / "b", progress=False)
    b.load_checkpoint(tmp_path / "old.pt")
    assert b.iteration == 1
    robust = Trainer(tiny(Method.SUPERVISED, budget=2, augment="robust"), data, tmp_path / "c", progress=False)
    with pytest.raises(WeightsError, match="augment"):
        robust.load_checkpoint(tmp_path / "old.pt")  # the old run used the default, "paper"


def test_resume_refuses_other_settings_and_garbage(data, tmp_path):
    a = Trainer(tiny(Method.SUPERVISED, budget=1), data, tmp_path, progress=False)
    a.run()
    other = Trainer(tiny(Method.SUPERVISED, budget=2, lr_bce=2e-3), data, tmp_path, progress=False)
    with pytest.raises(WeightsError, match="other settings"):
        other.load_checkpoint(tmp_path / "checkpoint.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsError):
        other.load_checkpoint(bad)


def test_config_validation():
    with pytest.raises(ValueError):
        TrainConfig(Method.SUPERVISED, 0)
    with pytest.raises(ValueError):
        TrainConfig(Method.MEAN_TEACHER, 10, ema_alpha=1.5)
    with pytest.raises(ValueError):
        TrainConfig(Method.SUPERVISED, 10, switch_dsc=0.0)


def test_train_data_rejects_bad_arrays(data):
    with pytest.raises(SegmentationError):
        TrainData(data.labeled_frames, data.labeled_masks[:3], data.unlabeled_frames)
    with pytest.raises(SegmentationError, match="0 and 1"):
        TrainData(data.labeled_frames, data.labeled_masks * 3, data.unlabeled_frames)
    with pytest.raises(SegmentationError, match="NaN"):
        TrainData(np.full((2, 70, 70), np.nan), np.zeros((2, 70, 70), np.uint8), data.unlabeled_frames)


# ---------------------------------------------------------------- augmentation


def test_resize_to_64():
    frames, masks = synthetic(3, 5)
    x, y = aug.resize_frames(frames), aug.resize_masks(masks)
    assert x.shape == y.shape == (3, 1, 64, 64)
    assert x.dtype == torch.float32 and float(x.min()) >= 0.0 and float(x.max()) <= 1.0
    assert float(y.min()) >= 0.0 and float(y.max()) <= 1.0
    hard = aug.resize_masks(masks, soft=False)
    assert set(torch.unique(hard).tolist()) <= {0.0, 1.0}
    assert torch.equal(hard, (y >= 0.5).float())


def test_same_spatial_params_give_the_same_geometry_for_teacher_and_student():
    frames, masks = synthetic(4, 6)
    x, y = aug.resize_frames(frames), aug.resize_masks(masks)
    g = torch.Generator().manual_seed(3)
    params = aug.sample_spatial(4, g)
    teacher_in = aug.warp(x, params)
    replay = aug.warp(x, params)
    assert torch.equal(teacher_in, replay)
    student_in = aug.intensity(teacher_in, aug.sample_intensity(4, g), g)
    # Intensity augmentation changes grey values only: the dark vein stays where the warped mask is.
    y_w = aug.warp(y, params, mode="nearest") > 0.5
    for i in range(4):
        inside = student_in[i][y_w[i]].mean()
        outside = student_in[i][~y_w[i]].mean()
        assert inside < outside
    assert not torch.equal(student_in, teacher_in)


def test_flip_and_inverse_warp():
    x = torch.zeros(1, 1, 64, 64)
    x[0, 0, 10, 5] = 1.0
    p = aug.SpatialParams(torch.tensor([True]), *(torch.zeros(1, dtype=torch.float64) for _ in range(3)))
    y = aug.warp(x, p, mode="nearest")
    assert (y[0, 0] > 0.5).nonzero().tolist() == [[10, 58]]
    smooth = aug.resize_frames(synthetic(2, 7)[0])
    smooth = torch.nn.functional.avg_pool2d(smooth, 5, 1, 2)
    params = aug.sample_spatial(2, torch.Generator().manual_seed(0))
    back = aug.warp(aug.warp(smooth, params), params, inverse=True)
    assert float((back - smooth)[..., 12:52, 12:52].abs().mean()) < 0.03


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_sampled_parameters_respect_table_two(seed):
    g = torch.Generator().manual_seed(seed)
    s = aug.sample_spatial(64, g)
    i = aug.sample_intensity(64, g)
    assert float(s.rotation_deg.abs().max()) <= 15.0 and float(s.shear_deg.abs().max()) <= 15.0
    assert float(s.aspect.abs().max()) <= 0.01
    assert float(i.add_grey.abs().max()) <= 15.0
    assert float(i.multiply.min()) >= 0.8 and float(i.multiply.max()) <= 1.2
    assert float(i.dropout.min()) >= 0.0 and float(i.dropout.max()) <= 0.05
    assert float(i.contrast.min()) >= 0.8 and float(i.contrast.max()) <= 1.2


def test_intensity_terms_follow_imgaug_semantics():
    g = torch.Generator().manual_seed(0)
    x = torch.full((1, 1, 8, 8), 100 / 255)
    none = aug.IntensityParams(*(torch.tensor([v], dtype=torch.float64) for v in (0.0, 1.0, 0.0, 1.0)))
    assert torch.allclose(aug.intensity(x, none, g), x)
    add = aug.IntensityParams(*(torch.tensor([v], dtype=torch.float64) for v in (15.0, 1.0, 0.0, 1.0)))
    assert torch.allclose(aug.intensity(x, add, g) * 255, torch.full_like(x, 115.0), atol=1e-4)
    contrast = aug.IntensityParams(*(torch.tensor([v], dtype=torch.float64) for v in (0.0, 1.0, 0.0, 1.2)))
    assert torch.allclose(aug.intensity(x, contrast, g) * 255, torch.full_like(x, (100 - 128) * 1.2 + 128), atol=1e-4)
    drop = aug.IntensityParams(*(torch.tensor([v], dtype=torch.float64) for v in (0.0, 1.0, 0.05, 1.0)))
    big = torch.full((1, 1, 200, 200), 0.5)
    frac = float((aug.intensity(big, drop, g) == 0).float().mean())
    assert 0.03 < frac < 0.07


def test_blur_smooths_each_image_by_its_own_sigma_and_keeps_the_mean():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(3, 1, 64, 64, generator=g)
    y = aug.gaussian_blur(x, torch.tensor([0.0, 0.5, 1.2], dtype=torch.float64))
    assert torch.allclose(y[0], x[0])  # sigma 0: unchanged
    stds = [float(y[i].std()) for i in range(3)]
    assert stds[0] > stds[1] > stds[2]  # more blur, less speckle variance
    assert torch.allclose(y.mean((1, 2, 3)), x.mean((1, 2, 3)), atol=2e-3)
    # A point spreads into the Gaussian of its sigma.
    d = torch.zeros(1, 1, 64, 64)
    d[0, 0, 32, 32] = 1.0
    k = aug.gaussian_blur(d, torch.tensor([1.0], dtype=torch.float64))[0, 0, 32]
    assert float(k[33] / k[32]) == pytest.approx(math.exp(-0.5), rel=1e-3)
    with pytest.raises(SegmentationError):
        aug.gaussian_blur(x, torch.tensor([1.0]))


def test_robust_set_blurs_about_half_and_widens_the_gain_while_paper_draws_no_blur():
    g = torch.Generator().manual_seed(1)
    i = aug.sample_intensity(4000, g, aug.ROBUST_RANGES)
    on = i.blur_sigma_px > 0
    assert 0.45 < float(on.double().mean()) < 0.55 and float(i.blur_sigma_px.max()) <= 1.2
    assert float(i.multiply.min()) < 0.65 and float(i.multiply.max()) > 1.45
    # The paper's set draws exactly what it drew before the blur existed.
    a, b = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    p = aug.sample_intensity(8, a)
    assert p.blur_sigma_px is None
    assert torch.equal(p.add_grey, aug._uniform(aug.PAPER_RANGES.add_grey, 8, b))
    with pytest.raises(ValueError):
        aug.AugmentRanges(blur_sigma_px=(0.0, 9.0))
    with pytest.raises(ValueError, match="augment"):
        TrainConfig(Method.MEAN_TEACHER, 10, augment="fancy")


def test_cli_augment_and_select_choices_are_the_library_ones():
    from app.cli.train import AUGMENT_CHOICES, SELECT_CHOICES
    from app.segmentation import training

    assert set(AUGMENT_CHOICES) == set(aug.AUGMENTATIONS)
    assert set(SELECT_CHOICES) == set(training.SELECT_CHOICES)


def test_robust_training_steps(data, tmp_path):
    torch.set_num_threads(1)
    trainer = Trainer(tiny(Method.MEAN_TEACHER, augment="robust"), data, tmp_path, progress=False)
    before = param_checksum(trainer.student)
    trainer.run()
    assert param_checksum(trainer.student) != before


def test_mean_teacher_student_and_teacher_see_the_same_geometry(data, tmp_path, monkeypatch):
    """Inside a mean-teacher step the teacher's input is the student's before intensity augmentation."""
    seen = {}
    real_intensity = aug.intensity

    def spy(x, params, gen):
        out = real_intensity(x, params, gen)
        seen.setdefault("pairs", []).append((x.clone(), out.clone()))
        return out

    trainer = Trainer(tiny(Method.MEAN_TEACHER), data, tmp_path, progress=False)
    real_forward = trainer._forward
    calls = []

    def fwd(model, x):
        calls.append((model is trainer.teacher, x.detach().clone()))
        return real_forward(model, x)

    monkeypatch.setattr(aug, "intensity", spy)
    monkeypatch.setattr(trainer, "_forward", fwd)
    trainer.step()
    teacher_inputs = [x for is_t, x in calls if is_t]
    assert len(teacher_inputs) == 1
    # The unlabeled intensity call is the second one; its input is exactly the teacher's input.
    unl_before, unl_after = seen["pairs"][1]
    assert torch.equal(unl_before, teacher_inputs[0])
    student_batch = [x for is_t, x in calls if not is_t][0]
    assert torch.equal(student_batch[2:], unl_after)


def _cli_supervised_lrs(tmp_path, budget: int, *extra: str) -> list[float]:
    """Train ``budget`` focal steps through the CLI; the lr of each step from train_log.csv."""
    import csv

    from app.cli import main as cli_main

    data_path = tmp_path / "tiny.npz"
    assert cli_main(["dataset", "simulate", "--out", str(data_path), "--volunteers", "2", "--frames", "4",
                     "--labeled", "2", "--seed", "3", "--no-progress"]) in (0, None)  # fmt: skip
    out = tmp_path / "run"
    rc = cli_main(["train", "--data", str(data_path), "--method", "supervised", "--budget", str(budget),
                   "--switch-iter", "0", "--eval-every", "0", *extra, "--out", str(out), "--threads", "1",
                   "--no-progress"])  # fmt: skip
    assert rc in (0, None)
    with (out / "train_log.csv").open() as f:
        return [float(r["lr"]) for r in csv.DictReader(f)]


def test_cli_lr_focal_sets_the_learning_rate(tmp_path):
    assert _cli_supervised_lrs(tmp_path, 2, "--lr-focal", "2e-4") == [2e-4, 2e-4]


def test_cli_anneal_iters_cosine_anneals_the_tail(tmp_path):
    from app.segmentation.training import ANNEAL_FLOOR

    lrs = _cli_supervised_lrs(tmp_path, 4, "--anneal-iters", "2")
    # Constant, then half way down the cosine, then the floor on the last step.
    assert lrs == pytest.approx([5e-4, 5e-4, 5e-4 * (ANNEAL_FLOOR + (1 - ANNEAL_FLOOR) / 2), 5e-4 * ANNEAL_FLOOR])


def test_anneal_iters_must_fit_the_budget():
    from app.segmentation.training import Method, TrainConfig

    with pytest.raises(ValueError, match="anneal_iters"):
        TrainConfig(Method.MEAN_TEACHER, budget_iters=10, anneal_iters=11)


def test_cli_train_pools_several_data_files(tmp_path, monkeypatch):
    from app.cli import main as cli_main
    from app.segmentation import training

    sim, ph = tmp_path / "sim.npz", tmp_path / "ph.npz"
    assert cli_main(["dataset", "simulate", "--out", str(sim), "--volunteers", "2", "--frames", "3",
                     "--labeled", "1", "--seed", "3", "--no-progress"]) in (0, None)  # fmt: skip
    assert cli_main(["dataset", "phantom", "--out", str(ph), "--frames", "4", "--no-progress"]) in (0, None)
    seen = []
    real = training.Trainer.__init__

    def spy(self, config, data, *a, **kw):
        seen.append(data)
        real(self, config, data, *a, **kw)

    monkeypatch.setattr(training.Trainer, "__init__", spy)
    rc = cli_main(["train", "--data", str(sim), str(ph), "--method", "mean_teacher", "--sup-budget", "1",
                   "--budget", "1", "--eval-every", "0", "--out", str(tmp_path / "run"), "--threads", "1",
                   "--no-progress"])  # fmt: skip
    assert rc in (0, None)
    # 3 labeled simulated frames + 4 phantoms; the 3 unlabeled simulated ones.
    assert [d.labeled_frames.shape[0] for d in seen] == [7, 7]
    assert [d.unlabeled_frames.shape[0] for d in seen] == [3, 3]


def test_cli_hard_fraction_reaches_the_trainer(tmp_path, trainer_configs):
    from app.cli import main as cli_main

    sim = tmp_path / "sim.npz"
    assert cli_main(["dataset", "simulate", "--out", str(sim), "--volunteers", "2", "--frames", "3",
                     "--labeled", "2", "--seed", "3", "--no-progress"]) in (0, None)  # fmt: skip
    rc = cli_main(["train", "--data", str(sim), "--method", "supervised", "--budget", "1", "--hard-fraction", "0.25",
                   "--eval-every", "0", "--out", str(tmp_path / "run"), "--threads", "1", "--no-progress"])  # fmt: skip
    assert rc in (0, None) and [c.hard_fraction for c in trainer_configs] == [0.25]
    rc = cli_main(["train", "--data", str(sim), "--method", "supervised", "--budget", "1", "--hard-fraction", "2",
                   "--eval-every", "0", "--out", str(tmp_path / "bad"), "--threads", "1", "--no-progress"])  # fmt: skip
    assert rc not in (0, None)  # a clear config error, not a crash


def test_rampup_follows_laine_and_aila_gaussian_and_then_holds():
    cfg = TrainConfig(Method.PI_MODEL, 100, rampup_iters=40, lambda2=2.0)
    w = [cfg.semi_weight(i) for i in range(100)]
    assert w[0] == pytest.approx(2.0 * math.exp(-5.0))
    assert w[20] == pytest.approx(2.0 * math.exp(-5.0 * 0.25))
    assert all(a < b for a, b in zip(w[:40], w[1:41], strict=True))  # rising up to the end of the ramp
    assert w[40:] == [2.0] * 60
    assert [TrainConfig(Method.PI_MODEL, 10).semi_weight(i) for i in (0, 9)] == [1.0, 1.0]  # the paper's
    for bad in (-1, 11):
        with pytest.raises(ValueError, match="rampup_iters"):
            TrainConfig(Method.PI_MODEL, 10, rampup_iters=bad)


@pytest.mark.parametrize("method", [Method.PI_MODEL, Method.MEAN_TEACHER])
def test_rampup_weighs_the_semi_supervised_term_of_the_step(method, data, tmp_path):
    torch.set_num_threads(1)
    m, n = data.labeled_frames.shape[0], data.unlabeled_frames.shape[0]
    for ramp in (0, 2):
        t = Trainer(tiny(method, rampup_iters=ramp), data, tmp_path / str(ramp), progress=False).step()
        w = 1.0 if ramp == 0 else math.exp(-5.0)
        assert t["semi"] > 0
        assert t["loss"] == pytest.approx((m * t["sup"] + w * n * t["semi"]) / (m + n), rel=1e-4)


def test_loss_weights_are_checked():
    for bad in ({"lambda2": -0.5}, {"lambda2": math.nan}, {"lambda1": 0.0}, {"lambda1": math.inf}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TrainConfig(Method.MEAN_TEACHER, 10, **bad)
    assert TrainConfig(Method.MEAN_TEACHER, 10, lambda2=0.0).semi_weight(3) == 0.0


def test_lambda2_zero_drops_only_the_unlabeled_term(data, tmp_path):
    # The ablation: the consistency term is still computed (and logged), but not in the loss.
    torch.set_num_threads(1)
    m, n = data.labeled_frames.shape[0], data.unlabeled_frames.shape[0]
    t = Trainer(tiny(Method.MEAN_TEACHER, lambda2=0.0), data, tmp_path / "l0", progress=False).step()
    assert t["semi"] > 0
    assert t["loss"] == pytest.approx(m * t["sup"] / (m + n), rel=1e-5)


def test_crossval_cli_lambda2_reaches_the_semi_supervised_trainer_only(tmp_path, trainer_configs, capsys):
    from app.cli import main as cli_main

    sim = tmp_path / "cv.npz"
    assert cli_main(["dataset", "simulate", "--out", str(sim), "--volunteers", "11", "--frames", "2",
                     "--labeled", "10", "--seed", "3", "--no-progress"]) in (0, None)  # fmt: skip
    base = ["crossval", "--data", str(sim), "--sup-budget", "1", "--budget", "1", "--folds", "1",
            "--methods", "mean_teacher", "--threads", "1", "--no-progress"]  # fmt: skip
    assert cli_main([*base, "--out", str(tmp_path / "run"), "--lambda2", "0"]) in (0, None)
    assert [(c.method, c.lambda2) for c in trainer_configs] == [(Method.SUPERVISED, 1.0), (Method.MEAN_TEACHER, 0.0)]
    capsys.readouterr()
    assert cli_main([*base, "--out", str(tmp_path / "bad"), "--lambda2", "-1"]) == 2
    assert "--lambda2" in capsys.readouterr().err


def test_crossval_cli_n_folds_splits_fewer_labeled_volunteers(tmp_path, capsys):
    import json

    from app.cli import main as cli_main

    sim = tmp_path / "cv.npz"
    assert cli_main(["dataset", "simulate", "--out", str(sim), "--volunteers", "4", "--frames", "2",
                     "--labeled", "3", "--seed", "3", "--no-progress"]) in (0, None)  # fmt: skip
    base = ["crossval", "--data", str(sim), "--sup-budget", "1", "--budget", "1", "--methods", "mean_teacher",
            "--threads", "1", "--no-progress", "--out", str(tmp_path / "run")]  # fmt: skip
    assert cli_main(base) == 2  # 3 labeled volunteers cannot make the paper's 5 folds
    assert "--n-folds" in capsys.readouterr().err
    assert cli_main([*base, "--n-folds", "1"]) == 2
    assert cli_main([*base, "--n-folds", "3", "--folds", "3"]) in (0, None)
    rows = json.loads((tmp_path / "run" / "fold3" / "results.json").read_text())
    assert {tuple(r["test_volunteers"]) for r in rows.values()} == {(2,)}


def test_cli_rampup_reaches_the_semi_supervised_trainer_only(tmp_path, trainer_configs):
    from app.cli import main as cli_main

    sim = tmp_path / "sim.npz"
    assert cli_main(["dataset", "simulate", "--out", str(sim), "--volunteers", "2", "--frames", "3",
                     "--labeled", "1", "--seed", "3", "--no-progress"]) in (0, None)  # fmt: skip
    rc = cli_main(["train", "--data", str(sim), "--method", "pi_model", "--sup-budget", "1", "--budget", "2",
                   "--rampup-iters", "2", "--eval-every", "0", "--out", str(tmp_path / "run"), "--threads", "1",
                   "--no-progress"])  # fmt: skip
    assert rc in (0, None)
    assert [(c.method, c.rampup_iters) for c in trainer_configs] == [(Method.SUPERVISED, 0), (Method.PI_MODEL, 2)]
    rc = cli_main(["train", "--data", str(sim), "--method", "pi_model", "--sup-budget", "1", "--budget", "2",
                   "--rampup-iters", "3", "--eval-every", "0", "--out", str(tmp_path / "bad"), "--threads", "1",
                   "--no-progress"])  # fmt: skip
    assert rc not in (0, None)  # ramp longer than the budget: a clear config error

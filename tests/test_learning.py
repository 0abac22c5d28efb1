"""Mask sets, augmentation, the controller's input layout and pairing, training round trips, losses."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from src.control.law import control_update
from src.core.training import (
    autocast,
    config_fingerprint,
    load_resume,
    resolve_precision,
    resume_state,
    run_steps,
    warmup_cosine,
)
from src.learning.augment import augment, module_geometry, select_captures
from src.learning.maskset import MaskSet, load_maskset, save_maskset
from src.learning.models import (
    MaskFiller,
    Reconstructor,
    VoltageEstimator,
    VoltagePredictor,
    controller_input,
    reconstructor_input,
    save_checkpoint,
)
from src.learning.train import (
    PairSampler,
    bce_dice_loss,
    controller_batch,
    dice_loss,
    evaluate_controller,
    pooled_masks,
    sample_pairs,
    split_by_base,
    train_controller,
    train_reconstructor,
)

SIZE = 32


def synthetic_set(n: int = 40, seed: int = 0) -> MaskSet:
    """Three vertical bars whose x position and length follow the three voltages."""
    rng = np.random.default_rng(seed)
    volts = rng.choice(np.arange(0, 5.01, 0.5), size=(n, 3)).astype(np.float32)
    masks = np.zeros((n, 3, SIZE, SIZE), bool)
    for i, v in enumerate(volts):
        for c in range(3):
            x = 4 + 10 * c + int(v[c])
            masks[i, c, 4:28 - int(v[c]), x:x + 3] = True
    meta = {"patch": {"size": SIZE, "margin": 0.15, "feather": 0.12}, "v_max": 5.0, "source": "synthetic"}
    return MaskSet(masks, volts, np.arange(n), [f"s{i}" for i in range(n)], meta)


def test_maskset_round_trip_is_bit_packed(tmp_path):
    ms = synthetic_set()
    save_maskset(tmp_path / "s.npz", ms)
    back = load_maskset(tmp_path / "s.npz")
    assert np.array_equal(back.masks, ms.masks) and np.array_equal(back.volts, ms.volts)
    assert back.meta["channel_order"] == ["left", "center", "right"] and back.ids == ms.ids
    assert (tmp_path / "s.npz").stat().st_size < ms.masks.size / 6  # 1 bit per pixel plus headers
    packed = load_maskset(tmp_path / "s.npz", unpack=False)
    assert packed.masks.shape == (40, 3, SIZE, SIZE // 8) and packed.masks.dtype == np.uint8
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        load_maskset(tmp_path / "nope.npz")


def test_controller_input_layout_and_voltage_map():
    cur = torch.zeros(2, 3, 8, 8, dtype=torch.bool)
    cur[:, 0] = True
    tgt = torch.zeros(2, 3, 8, 8, dtype=torch.bool)
    tgt[:, 2, 0, 0] = True
    x = controller_input(cur, tgt, torch.tensor([[5.0, 2.5, 0.0], [1.0, 0.0, 4.0]]), v_max=5.0)
    assert x.shape == (2, 9, 8, 8)
    assert x[:, 0].min() == 1 and x[:, 1:3].max() == 0  # current L, C, R
    assert x[0, 5, 0, 0] == 1 and x[:, 3:5].max() == 0  # target L, C, R
    assert torch.allclose(x[0, 6:9, 3, 5], torch.tensor([1.0, 0.5, 0.0]))  # v / V_max broadcast
    assert torch.allclose(x[1, 6:9].flatten(1).std(1), torch.zeros(3))
    r = reconstructor_input(cur, torch.tensor([[5.0, 2.5, 0.0], [1.0, 0.0, 4.0]]), missing=1, v_max=5.0)
    assert r.shape == (2, 5, 8, 8) and r[:, 0].min() == 1 and r[:, 1].max() == 0  # L, R present


def test_anchor_partner_pairing():
    ms = synthetic_set(10)
    masks = torch.from_numpy(ms.masks).float()
    anchors, partners = np.array([1, 2, 3]), np.array([7, 8, 9])
    x, y = controller_batch(masks, ms.volts, anchors, partners, 5.0, "absolute", torch.device("cpu"))
    assert torch.equal(x[:, :3].bool(), torch.from_numpy(ms.masks[anchors]))
    assert torch.equal(x[:, 3:6].bool(), torch.from_numpy(ms.masks[partners]))
    assert torch.allclose(x[:, 6:9, 0, 0], torch.from_numpy(ms.volts[anchors]) / 5)
    assert torch.allclose(y, torch.from_numpy(ms.volts[partners]) / 5)
    _, dy = controller_batch(masks, ms.volts, anchors, partners, 5.0, "delta", torch.device("cpu"))
    assert torch.allclose(dy, torch.from_numpy(ms.volts[partners] - ms.volts[anchors]) / 5)


def test_split_never_puts_copies_of_one_sample_on_both_sides():
    base = np.repeat(np.arange(50), 20)
    train, val = split_by_base(base, 0.1, 0)
    assert len(set(base[train]) & set(base[val])) == 0
    assert len(set(base[val])) == 5 and len(train) + len(val) == len(base)
    assert np.array_equal(split_by_base(base, 0.1, 0)[1], val)


def test_augmentation_is_deterministic_binary_and_identical_across_channels():
    ms = synthetic_set(6)
    same = MaskSet(np.repeat(ms.masks[:, :1], 3, axis=1), ms.volts, ms.base, ms.ids, dict(ms.meta))
    a = augment(same, 5, 30.0, 0.1, None, seed=3)
    b = augment(same, 5, 30.0, 0.1, None, seed=3)
    assert np.array_equal(a.masks, b.masks) and a.masks.dtype == bool
    assert len(a) == 30 and np.array_equal(a.base, np.repeat(same.base, 5))
    assert np.array_equal(a.volts[:5], same.volts[[0] * 5])
    assert np.array_equal(a.masks[0], same.masks[0])  # copy 0 is the original
    assert np.array_equal(a.masks[:, 0], a.masks[:, 1]) and np.array_equal(a.masks[:, 1], a.masks[:, 2])
    moved = [k for k in range(1, 5) if not np.array_equal(a.masks[k, 0], same.masks[0, 0])]
    assert moved  # the copies really are transformed
    area = same.masks[0, 0].sum()
    assert all(abs(int(a.masks[k, 0].sum()) - int(area)) < 0.35 * area for k in moved)  # rigid, no blur
    assert a.meta["augmentation"]["factor"] == 5
    assert not np.array_equal(augment(same, 5, 30.0, 0.1, None, seed=4).masks, a.masks)


def test_module_geometry_measures_tilt_and_offset():
    m = np.zeros((96, 96), bool)
    m[20:76, 44:52] = True  # upright bar at the centre
    tilt, dx, dy, _ = module_geometry(m)
    assert abs(tilt) < 1 and abs(dx) < 0.01 and abs(dy) < 0.01
    import cv2

    rot = cv2.warpAffine(m.astype(np.uint8), cv2.getRotationMatrix2D((48, 48), 30, 1.0), (96, 96)) > 0
    assert abs(abs(module_geometry(rot)[0]) - 30) < 3


def test_losses_on_hand_made_cases():
    target = torch.zeros(1, 8, 8)
    target[0, 2:6, 2:6] = 1
    perfect = (target * 2 - 1) * 20
    assert dice_loss(perfect, target) < 1e-3 and bce_dice_loss(perfect, target) < 1e-3
    inverted = -perfect
    assert dice_loss(inverted, target) > 0.95 and bce_dice_loss(inverted, target) > 10
    half = torch.zeros(1, 8, 8)
    assert abs(dice_loss(half, target).item() - (1 - 2 * 8 / (32 + 16 + 1) - 1 / 49)) < 0.05


def test_control_update_gain_clipping_and_nan():
    v = np.array([[1.0, 4.0, 2.0]])
    assert np.allclose(control_update(v, np.array([[3.0, 0.0, 2.0]]), 0.5, 5.0), [[2.0, 2.0, 2.0]])
    assert np.allclose(control_update(v, np.array([[30.0, -9.0, 2.0]]), 1.0, 5.0), [[5.0, 0.0, 2.0]])
    assert np.allclose(control_update(v, np.array([[np.nan, np.inf, 3.0]]), 0.5, 5.0), [[1.0, 4.0, 2.5]])


def _cfg(**kw) -> dict:
    cfg = {"kind": "controller", "variant": "paper", "pairs": "random", "predicts": "absolute", "gain": 0.5,
           "arch": {"channels": [8, 16, 16], "kernel": 5, "hidden": 16, "dropout": 0.1},
           "iterations": 6, "batch_size": 8, "lr": 1e-3, "warmup": 1, "smooth_l1_beta": 0.1, "eval_every": 2,
           "val_fraction": 0.2, "split_seed": 0, "seed": 0}
    return cfg | kw


def test_controller_train_round_trip_and_resume(tmp_path):
    save_maskset(tmp_path / "s.npz", synthetic_set())
    out, resume = tmp_path / "c.pt", tmp_path / "resume" / "c.pt"

    class Stop(Exception):
        pass

    def stop_at_four(record: dict) -> None:
        if record["step"] == 4:
            raise Stop

    with pytest.raises(Stop):
        train_controller(_cfg(), tmp_path / "s.npz", out, resume, on_eval=stop_at_four)
    assert resume.exists()
    result = train_controller(_cfg(), tmp_path / "s.npz", out, resume)
    assert result["resumed_from"] == 2 and [r["step"] for r in result["history"]] == [2, 4, 6]
    assert not resume.exists()
    ckpt = torch.load(out, weights_only=True)
    assert ckpt["meta"]["patch"]["size"] == SIZE and ckpt["meta"]["v_max"] == 5.0
    ctrl = VoltageEstimator.load(out)
    assert ctrl.model.encoder[0].kernel_size == (5, 5)  # the checkpoint rebuilds the network it describes
    ms = synthetic_set()
    v_hat = ctrl.estimate(ms.masks[:4], ms.masks[4:8], ms.volts[:4])
    assert v_hat.shape == (4, 3) and np.isfinite(v_hat).all()
    nxt = control_update(ms.volts[:4], v_hat, ctrl.gain, ctrl.v_max)
    assert nxt.min() >= 0 and nxt.max() <= 5
    metrics = evaluate_controller(ctrl, ms, np.arange(10), np.arange(10, 20))
    assert {"mae_volts", "mae_common_mode_volts", "mae_differential_volts", "anchor_dependence_volts"} <= set(metrics)


def test_warmup_cosine_schedule_at_step_0_the_end_of_warm_up_and_the_last_step():
    base = 1e-3
    # the controller's: base / warmup at step 0, base at the last warm-up step, then a cosine to 0.02 × base
    assert warmup_cosine(0, 100, base, 0.02, warmup=4) == pytest.approx(base / 4)
    assert warmup_cosine(3, 100, base, 0.02, warmup=4) == pytest.approx(base)
    assert warmup_cosine(4, 100, base, 0.02, warmup=4) == base
    last = base * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * 95 / 96)))
    assert warmup_cosine(99, 100, base, 0.02, warmup=4) == pytest.approx(last)
    assert warmup_cosine(100, 100, base, 0.02, warmup=4) == pytest.approx(0.02 * base)
    # the segmenter's: 0.1 × base at step 0, base where the cosine starts, 0.05 × base at its end
    assert warmup_cosine(0, 50, base, 0.05, warmup=10, warmup_start=0.1) == pytest.approx(0.1 * base)
    assert warmup_cosine(9, 50, base, 0.05, warmup=10, warmup_start=0.1) == pytest.approx(0.91 * base)
    assert warmup_cosine(10, 50, base, 0.05, warmup=10, warmup_start=0.1) == base
    assert warmup_cosine(50, 50, base, 0.05, warmup=10, warmup_start=0.1) == pytest.approx(0.05 * base)
    # the reconstructor's: no warm-up
    assert warmup_cosine(0, 10, base, 0.02) == base and warmup_cosine(9, 10, base, 0.02) > 0.02 * base


def test_fingerprints_keep_their_values_so_old_resume_states_still_match(tmp_path):
    data = tmp_path / "data.bin"
    data.write_bytes(bytes(range(256)) * 5000)  # past the 1 MiB head the mask-set fingerprint reads
    cfg = {"lr": 0.001, "seed": 0}
    assert config_fingerprint(cfg, data, 1 << 20) == "2c23547a079f18ca"  # controller, reconstructor
    assert config_fingerprint(cfg, data) == "491c5d82c784a989"  # segmenter: the whole COCO file
    assert config_fingerprint(cfg | {"lr": 0.002}, data) != "491c5d82c784a989"


def test_resume_state_is_refused_under_another_fingerprint(tmp_path):
    torch.manual_seed(0)
    model = torch.nn.Linear(2, 2)
    opt = torch.optim.Adam(model.parameters())
    path = tmp_path / "c.resume.pt"
    save_checkpoint(path, model, {"kind": "controller"}, resume_state(opt, 3, [{"step": 2}], "aaaa"))
    fresh = torch.nn.Linear(2, 2)
    fresh_opt = torch.optim.Adam(fresh.parameters())
    assert load_resume(path, "bbbb", fresh, fresh_opt, "c") == (0, [])
    assert not torch.equal(fresh.weight, model.weight)
    assert load_resume(tmp_path / "absent.pt", "aaaa", fresh, fresh_opt, "c") == (0, [])
    assert load_resume(path, "aaaa", fresh, fresh_opt, "c") == (3, [{"step": 2}])
    assert torch.equal(fresh.weight, model.weight)


def test_run_steps_sets_the_rate_before_each_step_and_checkpoints_all_but_the_last():
    opt = torch.optim.SGD(torch.nn.Linear(1, 1).parameters(), lr=1.0)
    seen, saved = [], []
    run_steps(opt, 1, 6, lambda i: i / 10, lambda i: 2 * i,
              lambda i, b: seen.append((i, b, opt.param_groups[0]["lr"])), "test", 3, saved.append)
    assert seen == [(i, 2 * i, i / 10) for i in range(1, 6)] and saved == [3]


def test_voltage_predictor_runs_channels_last_with_the_plain_layouts_output():
    torch.manual_seed(0)
    model = VoltagePredictor(9, (8, 8, 8), 8, 0.0, input_size=16, kernel=5).eval()
    assert model.encoder[0].weight.is_contiguous(memory_format=torch.channels_last)
    x = (torch.rand(3, 9, 48, 48) > 0.5).float()
    with torch.no_grad():
        fast = model(x)
        model.to(memory_format=torch.contiguous_format)  # the same layers in the plain layout, step by step
        h = torch.nn.functional.adaptive_avg_pool2d(x, 16)
        for layer in model.encoder:
            h = layer(h)
        assert h.is_contiguous()
        plain = model.head(h)
    torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-5)


def test_a_set_pooled_once_gives_the_network_what_it_pools_itself():
    torch.manual_seed(0)
    model = VoltagePredictor(9, (8, 8, 8), 8, 0.0, input_size=8, kernel=5).eval()
    ms = synthetic_set(5)
    pooled = pooled_masks(model, np.packbits(ms.masks, axis=-1), torch.device("cpu"), chunk=2)
    assert pooled.shape == (5, 3, 8, 8) and pooled.dtype == torch.float32
    anchors, partners, volts = np.array([0, 1, 2]), np.array([4, 3, 2]), ms.volts.astype(np.float32)
    x_small, _ = controller_batch(pooled, volts, anchors, partners, 5.0, "absolute", torch.device("cpu"))
    x_full, _ = controller_batch(torch.from_numpy(ms.masks).float(), volts, anchors, partners, 5.0, "absolute",
                                 torch.device("cpu"))
    assert x_small.shape[-1] == 8 and x_full.shape[-1] == SIZE
    with torch.no_grad():
        torch.testing.assert_close(model(x_small), model(x_full), rtol=1e-5, atol=1e-6)


def test_bf16_falls_back_to_fp32_where_the_cpu_has_no_bf16(monkeypatch):
    cpu = torch.device("cpu")
    assert resolve_precision("fp32", cpu) == "fp32"
    with pytest.raises(ValueError, match="'fp16'"):
        resolve_precision("fp16", cpu)
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False)
    assert resolve_precision("bf16", cpu) == "fp32"
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True)
    assert resolve_precision("bf16", cpu) == "bf16"
    with autocast("bf16", cpu):
        assert torch.nn.functional.linear(torch.ones(2, 3), torch.ones(4, 3)).dtype == torch.bfloat16
    with autocast("fp32", cpu):
        assert torch.nn.functional.linear(torch.ones(2, 3), torch.ones(4, 3)).dtype == torch.float32


def test_voltage_normalization_comes_from_the_checkpoint(tmp_path):
    torch.manual_seed(0)
    model = VoltagePredictor(9, (8, 8, 8), 8, 0.0)
    meta = {"kind": "controller", "variant": "paper", "arch": {"channels": [8, 8, 8], "hidden": 8, "dropout": 0.0},
            "patch": {"size": SIZE}, "gain": 0.5, "predicts": "absolute"}
    masks = synthetic_set(2).masks
    outs = []
    for v_max in (5.0, 10.0):
        save_checkpoint(tmp_path / "c.pt", model, meta | {"v_max": v_max})
        ctrl = VoltageEstimator.load(tmp_path / "c.pt")
        outs.append(ctrl.estimate(masks, masks, np.array([[5.0, 5.0, 5.0]] * 2)))
    # the same network sees v/V_max = 1 vs 0.5 and scales its output by V_max: both come from the checkpoint
    model.eval()
    for v_max, out in zip((5.0, 10.0), outs, strict=True):
        with torch.no_grad():
            x = controller_input(torch.as_tensor(masks), torch.as_tensor(masks), torch.full((2, 3), 5.0), v_max)
            np.testing.assert_allclose(out, model(x).numpy() * v_max, rtol=1e-5, atol=1e-5)
    assert not np.allclose(outs[0], outs[1])
    with pytest.raises(ValueError, match="not a reconstructor checkpoint"):
        MaskFiller.load(tmp_path / "c.pt")


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_reconstructor_trains_and_fills_only_single_missing_channels(tmp_path, monkeypatch, precision):
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True)  # the bf16 path on any CPU
    save_maskset(tmp_path / "s.npz", synthetic_set())
    cfg = {"kind": "reconstructor", "arch": {"base": 4}, "iterations": 4, "batch_size": 4, "lr": 1e-3,
           "eval_every": 2, "val_fraction": 0.2, "split_seed": 0, "seed": 0, "precision": precision}
    result = train_reconstructor(cfg, tmp_path / "s.npz", tmp_path / "r.pt")
    assert len(result["history"]) == 2 and "val_iou_left" in result["history"][-1]
    assert result["precision"] == precision and np.isfinite(result["history"][-1]["train_loss"])
    filler = MaskFiller.load(tmp_path / "r.pt")
    ms = synthetic_set(3)
    found = np.array([[False, True, True], [True, True, True], [False, False, True]])
    masks, filled = filler.fill(ms.masks, found, ms.volts)
    assert filled.tolist() == [[True, False, False], [False, False, False], [False, False, False]]
    assert np.array_equal(masks[1], ms.masks[1]) and np.array_equal(masks[2], ms.masks[2])
    assert isinstance(filler.model, Reconstructor)


def test_near_pairs_stay_within_the_radius_and_random_pairs_match_the_papers():
    ms = synthetic_set(200)
    idx = np.arange(150)
    rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(3)
    assert all(np.array_equal(a, b) for a, b in zip(PairSampler(idx, ms.volts, ms.base)(rng_a, 64),
                                                      sample_pairs(rng_b, idx, 64), strict=True))
    anchors, partners = PairSampler(idx, ms.volts, ms.base, near_fraction=1.0, near_radius_v=1.0)(
        np.random.default_rng(0), 500)
    assert set(partners) <= set(idx)
    assert np.abs(ms.volts[anchors] - ms.volts[partners]).max() <= 1.0 + 1e-6
    _, mixed = PairSampler(idx, ms.volts, ms.base, near_fraction=0.5)(np.random.default_rng(0), 500)
    far = np.abs(ms.volts[anchors] - ms.volts[mixed]).max(1) > 1.0
    assert 0.2 < far.mean() < 0.5  # about half the pairs random, most of those far
    with pytest.raises(ValueError, match="near_fraction"):
        PairSampler(idx, ms.volts, ms.base, near_fraction=1.5)


def test_delta_controller_carries_its_frame_and_near_pairs(tmp_path):
    ms = synthetic_set()
    ms.meta["frame"] = {"kind": "canonical", "window_frac": 0.2, "image_height": 480}
    save_maskset(tmp_path / "s.npz", ms)
    cfg = _cfg() | {"variant": "ours", "predicts": "delta", "near_fraction": 0.5, "near_radius_v": 1.0, "gain": 1.0}
    train_controller(cfg, tmp_path / "s.npz", tmp_path / "c.pt")
    ctrl = VoltageEstimator.load(tmp_path / "c.pt")
    assert ctrl.meta["frame"]["kind"] == "canonical" and ctrl.meta["near_pairs"]["fraction"] == 0.5
    assert ctrl.meta["predicts"] == "delta" and ctrl.gain == 1.0


def test_select_captures_keeps_the_named_captures_and_says_so():
    ids = ["grid_00000", "grid_00001", "pitch_+10/grid_00000", "context_pitch_-15/grid_00001"]
    base = MaskSet(np.zeros((4, 3, 8, 8), bool), np.arange(12, dtype=np.float32).reshape(4, 3), np.array([0, 1, 0, 1]),
                   ids, {"v_max": 5.0})
    level = select_captures(base, ["level"])
    assert level.ids == ids[:2] and level.volts[1, 0] == 3 and level.meta["captures"] == ["level"]
    assert select_captures(base, ["level", "pitch_*"]).ids == ids[:3]
    with pytest.raises(ValueError, match="no pair matches"):
        select_captures(base, ["tilted"])

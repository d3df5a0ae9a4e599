"""The training loop: stage 2 leaves stage 1 untouched, and a killed run resumes exactly."""

from __future__ import annotations

import json

import pytest
import torch
from _windows import ToyWindows, collate

from slotvla.actions import ActionCodec
from slotvla.model.config import DecoderConfig, EncoderConfig, preset_config
from slotvla.model.slotvla import SlotVLA
from slotvla.train.distributed import Runtime
from slotvla.train.stage1 import Stage1Objective, stage1_parameters
from slotvla.train.stage2 import Stage2Objective, freeze_stage1, frozen_modules, stage2_parameters
from slotvla.train.train_state import load_train_state
from slotvla.train.trainer import StepBatchSampler, TrainConfig, fit, lr_at

CPU = Runtime(rank=0, world=1, device=torch.device("cpu"))


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread (two spin against each other on a shared 2-core machine); restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


# a small model on 64 px frames keeps each step well under a second on a shared CPU
SMALL = {
    "num_slots": 6,
    "kept_slots": 2,
    "num_relation_queries": 4,
    "slot_iters": 2,
    "image_size": 64,
    "d_model": 64,
    "slot_mlp_hidden": 64,
    "encoder": EncoderConfig(grid=8, conv_channels=(16, 32, 32)),
    "decoder": DecoderConfig(d_model=64, n_layers=2, n_heads=4, d_ff=128),
}


def _model(variant: str = "orc", seed: int = 0) -> SlotVLA:
    torch.manual_seed(seed)
    return SlotVLA(preset_config(variant, "tiny", **SMALL))


def _data() -> ToyWindows:
    return ToyWindows(size=64)


def _stage1_state(model: SlotVLA) -> dict[str, torch.Tensor]:
    """Every parameter and buffer of the stage-1 modules, by its full name in the model."""
    frozen = frozen_modules(model)
    prefixes = [n for n, m in model.named_modules() if any(m is f for f in frozen)]
    return {
        k: v.detach().clone()
        for k, v in model.state_dict().items()
        if any(k == p or k.startswith(p + ".") for p in prefixes)
    }


def _stage1(model, tmp_path, **kw):
    cfg = TrainConfig(stage=1, steps=kw.pop("steps", 2), batch_size=2, warmup_steps=1, save_every=50, **kw)
    return fit(model, Stage1Objective(), stage1_parameters(model), _data(), collate, cfg, tmp_path, CPU, 3)


def _stage2(model, tmp_path, **kw):
    codec = ActionCodec((-1.0,) * 7, (1.0,) * 7)
    cfg = TrainConfig(stage=2, steps=kw.pop("steps", 3), batch_size=2, warmup_steps=1, save_every=50, **kw)
    return fit(
        model,
        Stage2Objective(codec),
        stage2_parameters(model),
        _data(),
        collate,
        cfg,
        tmp_path,
        CPU,
        3,
        prepare=freeze_stage1,
    )


def test_stage2_leaves_every_stage1_weight_bit_identical(tmp_path):
    model = _model()
    _stage1(model, tmp_path / "s1")
    stage1_before = _stage1_state(model)
    others_before = {n: p.detach().clone() for n, p in model.named_parameters() if n.startswith("decoder.")}
    _stage2(model, tmp_path / "s2")
    stage1_after = _stage1_state(model)
    assert stage1_before.keys() == stage1_after.keys() and len(stage1_before) > 50
    for n, t in stage1_before.items():
        assert torch.equal(t, stage1_after[n]), n
    changed = [n for n, p in model.named_parameters() if n in others_before and not torch.equal(p, others_before[n])]
    assert changed, "stage 2 did not train the action decoder"
    assert any(n.startswith("relation_encoder.") for n, p in model.named_parameters() if p.requires_grad)


def test_stage1_trains_exactly_the_stage1_modules(tmp_path):
    model = _model()
    before = {n: p.detach().clone() for n, p in model.named_parameters()}
    _stage1(model, tmp_path)
    stage1 = {id(p) for p in stage1_parameters(model)}
    for n, p in model.named_parameters():
        moved = not torch.equal(p.detach(), before[n])
        if id(p) not in stage1:
            assert not moved, f"stage 1 changed {n}"
    assert any(not torch.equal(p.detach(), before[n]) for n, p in model.named_parameters() if n.startswith("slot_"))


def test_dense_has_no_stage1():
    with pytest.raises(ValueError, match="dense"):
        stage1_parameters(_model("dense"))


class _Killed(RuntimeError):
    pass


def _killing(objective, calls: int):
    """The objective, but the process "dies" on its `calls`-th call (as a kill -9 would)."""
    count = {"n": 0}

    def run(model, batch, device):
        count["n"] += 1
        if count["n"] == calls:
            raise _Killed
        return objective(model, batch, device)

    return run


def test_a_killed_run_resumes_with_the_same_steps_and_optimizer_state(tmp_path):
    steps = 6

    def run(out, objective=None, model=None):
        model = model or _model()
        cfg = TrainConfig(stage=1, steps=steps, batch_size=2, warmup_steps=2, save_every=2)
        objective = objective or Stage1Objective()
        return model, fit(model, objective, stage1_parameters(model), _data(), collate, cfg, out, CPU, 3)

    ref_model, ref = run(tmp_path / "ref")
    assert ref.end_step == steps and not ref.resumed
    # killed during step 4: the last saved state is step 2, and steps 3 was logged after it
    with pytest.raises(_Killed):
        run(tmp_path / "cut", objective=_killing(Stage1Objective(), 4))
    log = tmp_path / "cut" / "loss_stage1.jsonl"
    assert [json.loads(x)["step"] for x in log.read_text().splitlines()] == [1, 2, 3]
    # the killed chunk's cost so far is kept in its last state, for the next chunk to count
    spent = json.loads((tmp_path / "cut" / "train_state_stage1" / "state.json").read_text())["extra"]["spent"]
    assert spent["cpu_s"] > 0 and spent["wall_s"] > 0 and "loss" in spent["final"]
    # the same command again, in a "new process": a freshly built model with other weights
    resumed_model, resumed = run(tmp_path / "cut", model=_model(seed=123))
    assert resumed.resumed and resumed.start_step == 2 and resumed.end_step == steps
    assert resumed.earlier_cpu_s == spent["cpu_s"] and resumed.earlier_wall_s == spent["wall_s"]
    assert [json.loads(x)["step"] for x in log.read_text().splitlines()] == list(range(1, steps + 1))
    for (n, a), b in zip(ref_model.state_dict().items(), resumed_model.state_dict().values(), strict=True):
        assert torch.equal(a, b), n
    # optimizer states agree too
    opt_a = torch.optim.AdamW(stage1_parameters(m_a := _model()))
    opt_b = torch.optim.AdamW(stage1_parameters(m_b := _model()))
    sa = load_train_state(tmp_path / "ref" / "train_state_stage1", m_a, opt_a, "cpu")
    sb = load_train_state(tmp_path / "cut" / "train_state_stage1", m_b, opt_b, "cpu")
    assert sa.step == sb.step == steps
    for pid, entries in opt_a.state_dict()["state"].items():
        for key, value in entries.items():
            assert torch.equal(value, opt_b.state_dict()["state"][pid][key]), (pid, key)
    # a finished run restarted is a no-op that reports the same end, and (as one killed while writing its
    # card would need) the throughput and final losses its last saved state measured, not none
    _, again = run(tmp_path / "cut")
    assert again.start_step == again.end_step == steps
    assert again.final == resumed.final and again.final["loss"] > 0
    assert again.frames_per_s == pytest.approx(resumed.frames_per_s, rel=1e-6) and again.frames_per_s > 0


def test_resume_refuses_a_different_setup(tmp_path):
    model = _model()
    _stage1(model, tmp_path, steps=1)
    cfg = TrainConfig(stage=1, steps=1, batch_size=2, warmup_steps=1, save_every=50)
    other = _model()
    with pytest.raises(ValueError, match="window"):
        fit(
            other,
            Stage1Objective(),
            stage1_parameters(other),
            _data(),
            collate,
            cfg,
            tmp_path,
            CPU,
            3,
            extra_state={"window": 5},
        )


def test_resume_refuses_another_budget(tmp_path):
    def run(**change):
        budget = {"steps": 2, "batch_size": 2, "lr": 1e-3, "warmup_steps": 1} | change
        other = _model()
        cfg = TrainConfig(stage=1, save_every=50, **budget)
        return fit(other, Stage1Objective(), stage1_parameters(other), _data(), collate, cfg, tmp_path, CPU, 3)

    assert run().end_step == 2
    assert run().start_step == 2  # the same budget: the finished run, resumed as a no-op
    for change in ({"steps": 4}, {"batch_size": 4}, {"lr": 5e-4}, {"warmup_steps": 2}):
        with pytest.raises(ValueError, match=r"saved with budget=.*resume with the same command"):
            run(**change)


def test_resume_refuses_a_stage_1_trained_again_but_takes_a_state_from_before_digests(tmp_path):
    def run(out, stop_after=None, **extra):
        other = _model()
        cfg = TrainConfig(stage=1, steps=2, batch_size=2, lr=1e-3, warmup_steps=1, save_every=1, stop_after=stop_after)
        return fit(other, Stage1Objective(), stage1_parameters(other), _data(), collate, cfg, out, CPU, 3,
                   extra_state=extra)  # fmt: skip

    assert run(tmp_path / "a", 1, init_digest="sha256:first").end_step == 1  # the first chunk
    with pytest.raises(ValueError, match=r"saved with init_digest='sha256:first', this run has 'sha256:again'"):
        run(tmp_path / "a", init_digest="sha256:again")  # its --init was trained again between the chunks
    assert run(tmp_path / "a", init_digest="sha256:first").end_step == 2
    run(tmp_path / "b", 1)  # a state saved before states kept the digest resumes
    assert run(tmp_path / "b", init_digest="sha256:any").start_step == 1


def test_sampler_batches_depend_only_on_seed_step_and_rank():
    a = StepBatchSampler(100, 4, seed=1, start=0, stop=10)
    b = StepBatchSampler(100, 4, seed=1, start=6, stop=10)
    assert list(a)[6:] == list(b)
    r0 = StepBatchSampler(100, 4, seed=1, start=0, stop=1, rank=0, world=2).indices(0)
    r1 = StepBatchSampler(100, 4, seed=1, start=0, stop=1, rank=1, world=2).indices(0)
    assert len(r0) == len(r1) == 4 and r0 != r1


def test_lr_schedule_warms_up_then_decays():
    cfg = TrainConfig(stage=1, steps=100, lr=1e-3, warmup_steps=10)
    assert lr_at(0, cfg) == pytest.approx(1e-4)
    assert lr_at(9, cfg) == pytest.approx(1e-3)
    assert lr_at(50, cfg) < lr_at(10, cfg)
    assert lr_at(100, cfg) == pytest.approx(1e-4)


def test_stage2_as_oc_builds_on_an_orc_stage1_checkpoint_and_keeps_its_encoder(tmp_path):
    from slotvla.checkpoint import save_checkpoint
    from slotvla.train.run import TrainRequest, build_model

    orc = _model("orc", seed=3)
    save_checkpoint(orc, tmp_path / "s1")
    req = TrainRequest(
        stage=2, data="-", out=str(tmp_path / "s2"), init=str(tmp_path / "s1"), overrides={"variant": "oc"}
    )
    oc = build_model(req)
    assert oc.cfg.variant == "oc" and orc.cfg.variant == "orc"
    assert not any(k.startswith("relation_encoder.") for k in oc.state_dict())
    before, after = _stage1_state(orc), _stage1_state(oc)
    assert before.keys() == after.keys() and len(before) > 50
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_as_variant_is_refused_without_a_stage1_checkpoint(tmp_path, capsys):
    from slotvla.cli import main

    with pytest.raises(SystemExit, match="--as-variant needs --stage 2 and --init"):
        main(["train", "--stage", "1", "--data", str(tmp_path), "--out", str(tmp_path / "o"), "--as-variant", "oc"])


def test_fed_token_noise_replaces_about_that_share_of_the_fed_bins_with_valid_bins():
    from slotvla.train.stage2 import corrupt_fed_bins

    torch.manual_seed(0)
    bins = torch.randint(0, 256, (64, 4, 7))
    assert torch.equal(corrupt_fed_bins(bins, 0.0, 256), bins)
    half = corrupt_fed_bins(bins, 0.5, 256)
    changed = (half != bins).float().mean().item()
    assert 0.4 < changed < 0.55  # a random bin equals the true one 1/256 of the time
    every = corrupt_fed_bins(bins, 1.0, 256)
    assert (every != bins).float().mean().item() > 0.98
    assert every.min() >= 0 and every.max() < 256 and every.dtype == torch.int64


def test_fed_token_noise_acts_only_while_training_and_never_on_the_targets():
    model = _model()
    codec = ActionCodec((-1.0,) * 7, (1.0,) * 7)
    batch = collate([_data()[i] for i in range(2)])
    clean, noisy = Stage2Objective(codec), Stage2Objective(codec, fed_token_noise=1.0)

    def loss(objective):
        torch.manual_seed(1)  # the same slot noise for both objectives
        return objective(model, batch, torch.device("cpu"))[0]["loss"].item()

    model.eval()
    assert loss(noisy) == loss(clean)
    model.train()
    assert loss(noisy) != loss(clean)
    with pytest.raises(ValueError, match="fed_token_noise"):
        Stage2Objective(codec, fed_token_noise=1.5)


def test_proprio_statistics_are_validated_and_applied_in_the_decoder_prefix():
    with pytest.raises(ValueError, match="proprio_mean and proprio_std"):
        preset_config("orc", "tiny", proprio_mean=(0.0,) * 8)
    with pytest.raises(ValueError, match="proprio_std must be > 0"):
        preset_config("orc", "tiny", proprio_mean=(0.0,) * 8, proprio_std=(0.0,) * 8)
    with pytest.raises(ValueError, match="need 8 values"):
        preset_config("orc", "tiny", proprio_mean=(0.0,) * 7, proprio_std=(1.0,) * 7)
    model = _model()
    proprio = torch.randn(3, 8)
    assert torch.equal(model.normalize_proprio(proprio), proprio)  # no statistics: o_t as is
    mean, std = tuple(range(8)), (2.0,) * 8
    model.cfg = model.cfg.replace(proprio_mean=mean, proprio_std=std)
    assert torch.allclose(model.normalize_proprio(proprio), (proprio - torch.tensor(mean)) / 2.0)


def _record(stage: int, out: str, steps: int, init: str | None = None) -> dict:
    return {"stage": stage, "out": out, "end_step": steps, "start_step": 0, "init": init, "data": "d",
            "split": "train", "windows": 10, "window": 4, "episodes": 2, "command": f"slotvla train --out {out}",
            "batch_size": 8, "world": 1, "lr": 1e-3, "device": "cpu", "seed": 0, "wall_s": 1.0,
            "frames_per_s": 9.0, "final": {"loss": 1.0}, "quality": None}  # fmt: skip


def test_history_keeps_a_continued_stage_and_replaces_a_resumed_chunk():
    from slotvla.model.config import preset_config
    from slotvla.train.card import history_after, render_card

    s1, s2 = _record(1, "s1", 100), _record(2, "s2", 200, init="s1")
    more = _record(2, "s2b", 300, init="s2")
    # stage 2 started from a stage-2 checkpoint: its whole history stays, the new run comes after
    runs = history_after([s1, s2], more, continued=True)
    assert [r["out"] for r in runs] == ["s1", "s2", "s2b"]
    card = render_card(preset_config("orc", "tiny").to_dict(), runs)
    assert "## Stage 2 (200 steps)" in card and "## Stage 2, continued from `s2` (300 more steps)" in card
    # the same command again in the same folder: the folder's own earlier chunk is replaced
    assert [r["out"] for r in history_after([s1, s2], _record(2, "s2", 200), continued=False)] == ["s1", "s2"]
    # a fresh stage 2 on a stage-1 checkpoint
    assert [r["out"] for r in history_after([s1], s2, continued=True)] == ["s1", "s2"]


def test_the_card_gives_each_run_its_cpu_hours_when_recorded():
    from slotvla.model.config import preset_config
    from slotvla.train.card import render_card

    s1 = {**_record(1, "s1", 100), "cpu_s": 9000.0}
    s2 = _record(2, "s2", 200, init="s1")  # written before runs recorded their CPU time
    card = render_card(preset_config("orc", "tiny").to_dict(), [s1, s2])
    stage1, stage2 = card.split("## Stage 2")
    assert "wall time 1 s, 2.50 CPU hours;" in stage1
    assert "wall time 1 s;" in stage2 and "CPU hours" not in stage2


def test_the_card_says_what_each_variant_reads_and_gives_dense_no_slot_settings():
    from slotvla.model.config import preset_config
    from slotvla.train.card import render_card

    runs = [_record(2, "s2", 200)]
    cards = {v: render_card(preset_config(v, "tiny").to_dict(), runs) for v in ("orc", "oc", "dense")}
    model = {v: card.split("## Stage")[0] for v, card in cards.items()}
    assert "24 relation queries: 28 visual tokens a step" in model["orc"]
    assert "kept slots 4), carryover on: 4 visual tokens a step" in model["oc"] and "relation" not in model["oc"]
    # dense's config keeps its preset's slot settings, which its network never uses: the card names none
    assert "256 dense visual tokens a step (no slots)" in model["dense"]
    assert not any(word in model["dense"] for word in ("slot iterations", "filter", "kept slots", "relation"))


def test_the_filter_ranking_term_joins_the_stage1_loss_only_when_weighted():
    from slotvla.train.losses import Stage1Weights

    model = _model()
    batch = collate([_data()[i] for i in range(2)])
    torch.manual_seed(0)
    plain, _ = Stage1Objective()(model, batch, torch.device("cpu"))
    torch.manual_seed(0)
    ranked, _ = Stage1Objective(Stage1Weights(relevance_rank=2.0))(model, batch, torch.device("cpu"))
    assert "loss_relevance_rank" not in plain
    assert ranked["loss_relevance_rank"].item() > 0
    others = sum(v for k, v in ranked.items() if k != "loss")
    assert ranked["loss"].item() == pytest.approx(others.item(), rel=1e-6)
    assert ranked["loss"].item() == pytest.approx(plain["loss"].item() + ranked["loss_relevance_rank"].item(), rel=1e-5)
    with pytest.raises(ValueError, match="relevance_rank"):
        Stage1Weights(relevance_rank=-1.0)


def test_stage1_matches_with_the_filter_relevance_when_asked():
    from slotvla.train.matcher import HungarianMatcher, MatcherConfig

    model = _model()
    batch = collate([_data()[i] for i in range(2)])
    matcher = HungarianMatcher(MatcherConfig(cost_l1=0.0, cost_giou=0.0, cost_relevance=1.0))
    torch.manual_seed(0)
    losses, ex = Stage1Objective(matcher=matcher)(model, batch, torch.device("cpu"))
    assert torch.isfinite(losses["loss"])
    # with the relevance term alone, the relevant objects of a frame take its slots ranked highest
    frame, slot, gt = ex["matching"].pairs()
    relevant = ex["gt_relevant"][frame, gt].bool()
    assert relevant.any()
    for f in frame[relevant].unique().tolist():
        mine = slot[relevant & (frame == f)]
        top = ex["relevance_logits"][f].topk(len(mine)).indices
        assert sorted(mine.tolist()) == sorted(top.tolist())

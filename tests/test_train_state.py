"""Training state round trip (safetensors + JSON), recovery from a cut-short save, the loss log."""

from __future__ import annotations

import json
import random
import shutil

import numpy as np
import torch

from slotvla.train.loss_log import LossLog, plot_loss_log, read_loss_log
from slotvla.train.train_state import find_train_state, load_train_state, save_train_state


def _model_and_optimizer(seed: int):
    torch.manual_seed(seed)
    model = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2, betas=(0.8, 0.95))
    return model, opt


def _train_steps(model, opt, n: int):
    for _ in range(n):
        loss = model(torch.randn(3, 4)).pow(2).mean()
        loss.backward()
        opt.step()
        opt.zero_grad()


def test_round_trip_restores_model_optimizer_step_and_rng(tmp_path):
    model, opt = _model_and_optimizer(0)
    _train_steps(model, opt, 3)
    random.seed(5)
    np.random.seed(6)
    save_train_state(tmp_path / "state", model, opt, step=3, extra={"stage": 1, "note": "x"})
    expected_draws = (torch.rand(3), np.random.rand(2), random.random())
    # and what training would do next from here
    ref_model, ref_opt = _model_and_optimizer(0)
    ref_model.load_state_dict(model.state_dict())
    ref_opt.load_state_dict(opt.state_dict())

    other, other_opt = _model_and_optimizer(1)  # different weights, fresh optimizer
    loaded = load_train_state(tmp_path / "state", other, other_opt, "cpu")
    assert loaded.step == 3 and loaded.extra == {"stage": 1, "note": "x"}
    for a, b in zip(model.state_dict().values(), other.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    draws = (torch.rand(3), np.random.rand(2), random.random())
    assert torch.equal(draws[0], expected_draws[0]) and np.array_equal(draws[1], expected_draws[1])
    assert draws[2] == expected_draws[2]
    s1, s2 = opt.state_dict(), other_opt.state_dict()
    assert s1["param_groups"] == s2["param_groups"]
    for pid in s1["state"]:
        for name, value in s1["state"][pid].items():
            assert torch.equal(value, s2["state"][pid][name])
    # the restored optimizer continues exactly like the original one
    torch.manual_seed(9)
    _train_steps(ref_model, ref_opt, 2)
    torch.manual_seed(9)
    _train_steps(other, other_opt, 2)
    for a, b in zip(ref_model.state_dict().values(), other.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_no_pickle_in_the_state(tmp_path):
    model, opt = _model_and_optimizer(0)
    _train_steps(model, opt, 1)
    d = save_train_state(tmp_path / "state", model, opt, step=1)
    assert sorted(p.name for p in d.iterdir()) == [
        "model.safetensors",
        "optimizer.safetensors",
        "rng.safetensors",
        "state.json",
    ]
    json.loads((d / "state.json").read_text())


def test_a_save_cut_short_falls_back_to_the_previous_state(tmp_path):
    model, opt = _model_and_optimizer(0)
    save_train_state(tmp_path / "state", model, opt, step=10)
    # simulate a kill between "rename the old copy away" and "rename the new copy in"
    (tmp_path / "state").rename(tmp_path / "state.old")
    (tmp_path / "state.tmp").mkdir()
    assert find_train_state(tmp_path / "state") == tmp_path / "state.old"
    other, other_opt = _model_and_optimizer(1)
    assert load_train_state(tmp_path / "state", other, other_opt, "cpu").step == 10
    save_train_state(tmp_path / "state", other, other_opt, step=11)
    assert not (tmp_path / "state.old").exists() and not (tmp_path / "state.tmp").exists()
    shutil.rmtree(tmp_path / "state")
    assert find_train_state(tmp_path / "state") is None


def test_loss_log_drops_steps_past_the_resume_point_and_plots(tmp_path):
    path = tmp_path / "loss.jsonl"
    log = LossLog(path)
    for step in range(1, 8):
        log.append(step, {"loss": 1.0 / step, "loss_box": 2.0 / step, "lr": 0.1})
    with path.open("a") as f:
        f.write('{"step": 8, "loss": 0.')  # torn line from a kill
    assert [r["step"] for r in read_loss_log(path)] == list(range(1, 8))
    log = LossLog(path, resume_step=5)  # the last saved state was at step 5
    log.append(6, {"loss": 0.5})
    assert [r["step"] for r in read_loss_log(path)] == [1, 2, 3, 4, 5, 6]
    png = plot_loss_log(path, tmp_path / "loss.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

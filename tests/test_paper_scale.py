"""The paper-scale path on tiny random DINOv2, SigLIP and Llama folders made here with transformers.

The folders are read by the same code as pretrained ones: both vision layouts (two transformers
folders, or one fused Prismatic folder), the instruction through the LM's own tokenizer and embedding
table, one step of each training stage, a checkpoint that holds only the trained parts, a server
started with `slotvla serve --device cpu`, and the refusal of a missing or different base folder.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from _windows import ToyWindows, collate
from safetensors import safe_open

from slotvla.checkpoint import WEIGHTS_FILE, CheckpointError, load_checkpoint, save_checkpoint
from slotvla.model.bases import save_prismatic_folder, write_random_bases
from slotvla.model.config import preset_config, with_bases
from slotvla.model.slotvla import SlotVLA
from slotvla.model.tokenizer import PROMPT
from slotvla.policy import SlotVLAPolicy

ROOT = Path(__file__).resolve().parents[1]
DINO = {"hidden_size": 32, "num_hidden_layers": 2, "num_attention_heads": 2, "mlp_ratio": 2, "patch_size": 16,
        "image_size": 64}
SIGLIP = {"hidden_size": 48, "intermediate_size": 64, "num_hidden_layers": 2, "num_attention_heads": 2,
          "patch_size": 16, "image_size": 64}
LLAMA = {"model_type": "llama", "hidden_size": 64, "intermediate_size": 128, "num_hidden_layers": 2,
         "num_attention_heads": 4, "num_key_value_heads": 4, "vocab_size": 128, "max_position_embeddings": 256}
# the paper preset at a width a shared CPU trains in seconds; everything else comes from the folders
SMALL = {"d_model": 64, "n_heads": 4, "slot_mlp_hidden": 64, "num_slots": 6, "kept_slots": 2,
         "num_relation_queries": 4, "slot_iters": 2}
INSTRUCTION = "put the red block on the green block"


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def bases(tmp_path_factory) -> dict[str, str]:
    """Separate "dino", "siglip" and "llm" folders of random weights (the LM with its tokenizer)."""
    torch.manual_seed(0)
    return write_random_bases(tmp_path_factory.mktemp("bases"), DINO, SIGLIP, LLAMA)


@pytest.fixture(scope="module")
def fused(bases, tmp_path_factory) -> str:
    """The same two towers in one fused Prismatic folder."""
    from transformers import Dinov2Model, SiglipVisionModel

    dino = Dinov2Model.from_pretrained(bases["dino"], local_files_only=True)
    siglip = SiglipVisionModel.from_pretrained(bases["siglip"], local_files_only=True)
    return str(save_prismatic_folder(dino, siglip, tmp_path_factory.mktemp("fused") / "vision"))


def _config(variant: str = "orc", **roles: str):
    return with_bases(preset_config(variant, "paper", **SMALL), **roles)


def _fit(model, stage: int, out: Path):
    from slotvla.actions import ActionCodec
    from slotvla.train.distributed import Runtime
    from slotvla.train.stage1 import Stage1Objective, stage1_parameters
    from slotvla.train.stage2 import Stage2Objective, freeze_stage1, stage2_parameters
    from slotvla.train.trainer import TrainConfig, fit

    cfg = TrainConfig(stage=stage, steps=1, batch_size=2, warmup_steps=1, save_every=50, lr=1e-2)
    cpu = Runtime(rank=0, world=1, device=torch.device("cpu"))
    if stage == 1:
        objective, trainable, prepare = Stage1Objective(), stage1_parameters(model), None
    else:
        objective, trainable = Stage2Objective(ActionCodec((-1.0,) * 7, (1.0,) * 7)), stage2_parameters(model)
        prepare = freeze_stage1
    fit(model, objective, trainable, ToyWindows(size=64, window=2), collate, cfg, out / "run", cpu, 2, prepare=prepare)
    return trainable


def _keys(file: Path) -> set[str]:
    with safe_open(str(file), "pt") as f:
        return set(f.keys())


def test_config_takes_the_shapes_and_digests_from_the_folders(bases):
    cfg = _config(**bases)
    assert cfg.image_size == 64 and cfg.encoder.grid == 4 and cfg.encoder.kind == "prismatic"
    assert cfg.decoder.d_model == 64 and cfg.tokenizer == "llm"
    assert set(cfg.bases) == {"dino", "siglip", "llm"}
    assert all(e["digest"].startswith("sha256:") and len(e["digest"]) == 71 for e in cfg.bases.values())
    assert cfg.encoder.dino_config["hidden_size"] == 32 and cfg.encoder.siglip_config["hidden_size"] == 48


def test_fused_prismatic_folder_gives_the_same_towers_as_two_folders(bases, fused):
    torch.manual_seed(0)
    separate = SlotVLA(_config(**bases))
    torch.manual_seed(0)
    one = SlotVLA(_config(vision=fused, llm=bases["llm"]))
    images = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        for a, b in ((separate.encoder.backbone.dino, one.encoder.backbone.dino),
                     (separate.encoder.backbone.siglip, one.encoder.backbone.siglip)):
            torch.testing.assert_close(
                a(pixel_values=images).last_hidden_state, b(pixel_values=images).last_hidden_state
            )
    with safe_open(str(Path(bases["dino"]) / "model.safetensors"), "pt") as f:
        name = next(k for k in f.keys() if k.endswith("patch_embeddings.projection.weight"))  # noqa: SIM118
        torch.testing.assert_close(one.encoder.backbone.dino.embeddings.patch_embeddings.projection.weight,
                                   f.get_tensor(name))


def test_instruction_goes_through_the_llms_tokenizer_and_embedding_table(bases):
    from transformers import AutoTokenizer

    model = SlotVLA(_config(**bases))
    own = AutoTokenizer.from_pretrained(bases["llm"], local_files_only=True)
    ids = model.tokenizer.encode(INSTRUCTION)
    assert ids == own(PROMPT.format(instruction=INSTRUCTION))["input_ids"]
    assert ids[0] == own.bos_token_id and own.unk_token_id not in ids  # every word is in the LM's vocabulary
    table = model.decoder.backbone.lm.get_input_embeddings().weight
    with safe_open(str(Path(bases["llm"]) / "model.safetensors"), "pt") as f:
        torch.testing.assert_close(table, f.get_tensor("model.embed_tokens.weight"))
    t = torch.tensor([ids])
    with torch.no_grad():
        expected = model.language(table[t]) + model.language_pos.weight[: len(ids)]
        torch.testing.assert_close(model.encode_language(t), expected)
    assert not table.requires_grad


def test_trains_both_stages_saves_only_trained_parts_and_serves_over_grpc(bases, tmp_path, capsys):
    from slotvla.train.run import TrainRequest, build_model

    model = build_model(TrainRequest(stage=1, data="", out="", preset="paper", overrides=SMALL, bases=bases))
    base_keys = model.base_state_keys()
    assert any(".dino." in k for k in base_keys) and any(".lm." in k for k in base_keys)
    assert not any("lora_" in k for k in base_keys)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    trainable = _fit(model, 1, tmp_path / "s1")
    assert not {id(p) for p in model.base_parameters()} & {id(p) for p in trainable}
    after = model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in base_keys), "stage 1 left the pretrained bases alone"
    assert not torch.equal(before["encoder.backbone.proj.weight"], after["encoder.backbone.proj.weight"])
    save_checkpoint(model, tmp_path / "s1")

    # stage 2 from the stage-1 checkpoint: the bases are read again from their folders
    model = build_model(TrainRequest(stage=2, data="", out="", init=str(tmp_path / "s1")))
    lora = {k: v.clone() for k, v in model.state_dict().items() if "lora_B" in k}
    assert lora and all(not v.any() for v in lora.values()), "peft starts every LoRA B at zero"
    _fit(model, 2, tmp_path / "s2")
    assert any(model.state_dict()[k].any() for k in lora), "stage 2 trained the LoRA adapters"
    assert all(torch.equal(before[k], model.state_dict()[k]) for k in base_keys), "and no base weight"
    ckpt = save_checkpoint(model, tmp_path / "s2")

    # the checkpoint and the training state hold the trained parts only, and no byte of the bases
    saved = _keys(ckpt / WEIGHTS_FILE)
    state = model.state_dict()
    assert saved == set(state) - base_keys and any("lora_A" in k for k in saved)
    for part in ("slot_attention.", "slot_filter.", "relation_encoder.", "encoder.backbone.proj.", "decoder.head."):
        assert any(k.startswith(part) for k in saved), part
    assert not saved & base_keys
    assert not _keys(tmp_path / "s2" / "run" / "train_state_stage2" / WEIGHTS_FILE) & base_keys
    trained_bytes = sum(state[k].numel() * state[k].element_size() for k in saved)
    assert (ckpt / WEIGHTS_FILE).stat().st_size < trained_bytes + 64 * 1024  # tensors + header, nothing else
    config = json.loads((ckpt / "config.json").read_text())
    assert config["bases"] == model.cfg.bases and config["tokenizer"] == "llm"
    card = (ckpt / "README.md").read_text()
    assert all(e["path"] in card and e["digest"] in card for e in model.cfg.bases.values())

    # `slotvla info --checkpoint` reports the bases
    from slotvla.cli import main

    assert main(["info", "--checkpoint", str(ckpt), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["bases"] == model.cfg.bases and info["tokenizer"] == "llm"

    # reloaded, it acts as the trained model did
    policy = SlotVLAPolicy.from_checkpoint(ckpt)
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (5, 1, 1, 64, 64, 3), dtype=np.uint8)
    # within every entry's physical range (the server refuses proprio outside it: PolicySpec.proprio_range)
    proprio = rng.uniform(-0.5, 0.5, size=(5, 1, 8)).astype(np.float32)
    state_ = policy.new_episode(INSTRUCTION, seed=3)
    local = []
    for t in range(5):
        result = policy.step([state_], images[t], proprio[t])
        state_ = result.states[0]
        local.append(result.actions[0])

    # served by `slotvla serve --device cpu` over gRPC on loopback: ModelInfo names the bases, 5 steps act alike
    from slotvla_client import PolicyClient
    from slotvla_server.spawn import spawned_server

    with (
        spawned_server(ckpt, "--device", "cpu", metrics_port=-1, timeout_s=240) as server,
        PolicyClient(server.target, timeout_s=60.0) as client,
    ):
        info = client.model_info()
        assert info.device == "cpu" and info.compute_dtype == "float32" and info.preset == "paper"
        assert {(b.role, b.path, b.digest) for b in info.bases} == {
            (r, e["path"], e["digest"]) for r, e in model.cfg.bases.items()
        }
        with client.start_episode(INSTRUCTION, seed=3) as episode:
            for t in range(5):
                served = episode.act({"agentview": images[t, 0, 0]}, proprio[t, 0])
                np.testing.assert_allclose(served.values, local[t], atol=1e-5)
                assert served.tokens["language"] == len(policy.tokenizer.encode(INSTRUCTION))
    assert server.process.returncode == 0  # SIGTERM: drained, exit 0


def test_missing_or_different_base_folder_is_refused_naming_it_and_the_digest(bases, tmp_path):
    copies = {role: str(shutil.copytree(folder, tmp_path / role)) for role, folder in bases.items()}
    model = SlotVLA(_config("oc", **copies))
    ckpt = save_checkpoint(model, tmp_path / "ckpt")
    llm = model.cfg.bases["llm"]

    shutil.move(copies["llm"], tmp_path / "moved")
    with pytest.raises(CheckpointError) as missing:
        load_checkpoint(ckpt)
    assert f"folder {llm['path']} is missing" in str(missing.value) and llm["digest"] in str(missing.value)
    served = subprocess.run(
        [sys.executable, "-m", "slotvla.cli", "serve", "--checkpoint", str(ckpt), "--host", "127.0.0.1",
         "--port", "0", "--metrics-port", "-1"],
        capture_output=True, text=True, timeout=300,
    )
    assert served.returncode == 2 and f"folder {llm['path']} is missing" in served.stderr, served.stderr[-2000:]

    shutil.move(tmp_path / "moved", copies["llm"])
    config = json.loads((Path(copies["llm"]) / "config.json").read_text())
    (Path(copies["llm"]) / "config.json").write_text(json.dumps({**config, "rms_norm_eps": 1e-5}))
    with pytest.raises(CheckpointError) as different:
        SlotVLAPolicy.from_checkpoint(ckpt)
    message = str(different.value)
    assert f"folder {llm['path']} has content digest sha256:" in message and f"expected {llm['digest']}" in message


def test_bf16_path_runs_through_the_same_code_on_cpu(bases, tmp_path):
    """The GPU's compute dtype (bf16 towers and LM, bf16 autocast), exercised on the CPU."""
    ckpt = save_checkpoint(SlotVLA(_config(**bases)), tmp_path / "ckpt")
    policy = SlotVLAPolicy.from_checkpoint(ckpt, "cpu", compute_dtype=torch.bfloat16)
    assert policy.model.encoder.backbone.siglip.dtype == torch.bfloat16
    assert policy.model.decoder.backbone.lm.get_input_embeddings().weight.dtype == torch.bfloat16
    assert policy.model.decoder.head.weight.dtype == torch.float32  # trained parts stay float32
    assert policy.spec.compute_dtype == "bfloat16"
    rng = np.random.default_rng(1)
    states = [policy.new_episode(INSTRUCTION, seed=i) for i in range(2)]
    for _ in range(2):
        result = policy.step(states, rng.integers(0, 256, (2, 1, 64, 64, 3), dtype=np.uint8), np.zeros((2, 8), "f4"))
        states = result.states
        assert result.actions.shape == (2, 7) and np.isfinite(result.actions).all()
    assert states[0].slots.dtype == torch.float32


def test_gpu_check_script_refuses_without_cuda_and_runs_tiny_on_cpu(bases, tmp_path):
    script = [sys.executable, "-m", "slotvla_bench.paper_scale"]
    if not torch.cuda.is_available():
        refused = subprocess.run(script, capture_output=True, text=True, timeout=300, cwd=ROOT)
        assert refused.returncode == 2 and "needs CUDA" in refused.stderr
    out = subprocess.run(
        [*script, "--tiny", "--device", "cpu", "--steps", "1", "--train-steps", "1",
         "--work", str(tmp_path), "--dino", bases["dino"], "--siglip", bases["siglip"], "--llm", bases["llm"]],
        capture_output=True, text=True, timeout=600, cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr[-4000:]
    report = json.loads(out.stdout)
    for key in ("served_b1_step_ms_p50", "served_b16_step_ms_p50", "served_b16_action_tokens_per_s",
                "inprocess_b1_step_ms_p50", "inprocess_b16_step_ms_p50"):
        assert report[key] > 0, key
    assert report["train_stage1"]["steps"] == 1 and report["train_stage2"]["steps"] == 1
    assert report["inprocess_b16_peak_gpu_memory_gib"] is None and report["random_bases"] == []
    assert set(report["bases"]) == {"dino", "siglip", "llm"} and report["checkpoint_bytes"] > 0

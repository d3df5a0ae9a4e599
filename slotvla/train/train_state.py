"""Resumable training state: model, optimizer, step and RNG states as safetensors + JSON (no pickle).

Layout of a state directory (written atomically: a new copy is renamed over the old one, so a run
killed mid-save resumes from the previous save):

    model.safetensors      the model's parameters and buffers (less the weights of its pretrained bases,
                           which the model reads from their folders: see slotvla/model/bases.py)
    optimizer.safetensors  every tensor of optimizer.state_dict()["state"], keyed "<param>.<name>"
    rng.safetensors        torch CPU (and CUDA) generator states
    state.json             step, param_groups, the non-tensor optimizer entries, Python/NumPy RNG
                           states, and whatever the trainer puts in `extra`
"""

from __future__ import annotations

import json
import random
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, load_model, save_file, save_model

STATE_FILES = ("model.safetensors", "optimizer.safetensors", "rng.safetensors", "state.json")


@dataclass(frozen=True)
class LoadedState:
    """What `load_train_state` restored: the step to continue from and the trainer's extra entries."""

    step: int
    extra: dict[str, Any]


def _optimizer_to_files(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, entries in sd["state"].items():
        for name, value in entries.items():
            if torch.is_tensor(value):
                tensors[f"{pid}.{name}"] = value.detach().contiguous().cpu()
            else:
                scalars.setdefault(str(pid), {})[name] = value
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def _optimizer_from_files(
    optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict[str, Any]
) -> None:
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        pid, name = key.split(".", 1)
        state.setdefault(int(pid), {})[name] = value
    for pid, entries in meta["scalars"].items():
        state.setdefault(int(pid), {}).update(entries)
    groups = meta["param_groups"]
    for g in groups:
        if "betas" in g:
            g["betas"] = tuple(g["betas"])  # JSON turned the tuple into a list
    optimizer.load_state_dict({"state": state, "param_groups": groups})


def _rng_to_files() -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    tensors = {"torch_cpu": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        tensors["torch_cuda"] = torch.cuda.get_rng_state()
    np_state = np.random.get_state()
    py_state = random.getstate()
    meta = {
        "numpy": [np_state[0], np_state[1].tolist(), int(np_state[2]), int(np_state[3]), float(np_state[4])],
        "python": [py_state[0], list(py_state[1]), py_state[2]],
    }
    return tensors, meta


def _rng_from_files(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    torch.set_rng_state(tensors["torch_cpu"])
    if "torch_cuda" in tensors and torch.cuda.is_available():
        torch.cuda.set_rng_state(tensors["torch_cuda"])
    n = meta["numpy"]
    np.random.set_state((n[0], np.array(n[1], dtype=np.uint32), *n[2:]))
    p = meta["python"]
    random.setstate((p[0], tuple(p[1]), p[2]))


def _base_keys(model: torch.nn.Module) -> set[str]:
    """state_dict keys of a SlotVLA's pretrained bases (read from folders, never saved); else empty."""
    keys = getattr(model, "base_state_keys", None)
    return keys() if callable(keys) else set()


def save_train_state(
    directory: str | Path,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    step: int,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write the full training state to `directory` atomically; returns the directory."""
    directory = Path(directory)
    tmp = directory.with_name(directory.name + ".tmp")
    old = directory.with_name(directory.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    base = _base_keys(model)
    if base:
        state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items() if k not in base}
        save_file(state, str(tmp / "model.safetensors"))
    else:
        save_model(model, str(tmp / "model.safetensors"))
    opt_tensors, opt_meta = _optimizer_to_files(optimizer)
    save_file(opt_tensors, str(tmp / "optimizer.safetensors"))
    rng_tensors, rng_meta = _rng_to_files()
    save_file(rng_tensors, str(tmp / "rng.safetensors"))
    state = {"step": int(step), "optimizer": opt_meta, "rng": rng_meta, "extra": extra or {}}
    (tmp / "state.json").write_text(json.dumps(state))
    if directory.exists():
        shutil.rmtree(old, ignore_errors=True)
        directory.rename(old)
    tmp.rename(directory)
    shutil.rmtree(old, ignore_errors=True)
    return directory


def find_train_state(directory: str | Path) -> Path | None:
    """The complete state directory to resume from (the previous copy if a save was cut short)."""
    directory = Path(directory)
    for candidate in (directory, directory.with_name(directory.name + ".old")):
        if all((candidate / f).is_file() for f in STATE_FILES):
            return candidate
    return None


def load_train_state(
    directory: str | Path,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    device: str | torch.device,
) -> LoadedState:
    """Restore model, optimizer and RNG states saved by `save_train_state`; returns step and extra."""
    found = find_train_state(directory)
    if found is None:
        raise FileNotFoundError(f"no complete training state in {directory} (expected {', '.join(STATE_FILES)})")
    state = json.loads((found / "state.json").read_text())
    missing, unexpected = load_model(model, str(found / "model.safetensors"), strict=False, device=str(device))
    missing = set(missing) - _base_keys(model)
    if missing or unexpected:
        raise ValueError(
            f"training state {found} does not fit the model: missing {sorted(missing)[:5]}, "
            f"unexpected {sorted(unexpected)[:5]}"
        )
    # on the CPU: load_state_dict moves each entry to its parameter's device, except AdamW's `step`,
    # which must stay on the CPU unless the optimizer is capturable or fused
    opt_tensors = load_file(str(found / "optimizer.safetensors"))
    _optimizer_from_files(optimizer, opt_tensors, state["optimizer"])
    _rng_from_files(load_file(str(found / "rng.safetensors")), state["rng"])
    return LoadedState(step=int(state["step"]), extra=state["extra"])

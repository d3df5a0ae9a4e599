"""Pretrained base models read from local folders, referenced by folder and content digest.

A model built on pretrained parts names them in `ModelConfig.bases`, one entry per role:

    "dino"    a transformers Dinov2Model folder (config.json + model.safetensors)
    "siglip"  a transformers SiglipVisionModel folder (or a full SiglipModel: its vision tower is read)
    "vision"  instead of dino + siglip: this project's fused Prismatic folder (see `save_prismatic_folder`)
    "llm"     a transformers causal LM folder with its tokenizer (the Llama-2 decoder)

Each entry is {"path": folder, "digest": "sha256:<hex>"}. The digest covers every file of the
folder (names and bytes), so a checkpoint refuses to load on top of another or a modified base.
Nothing here ever reaches a hub: every load passes `local_files_only=True`.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import torch
from torch import nn

ROLES: tuple[str, ...] = ("vision", "dino", "siglip", "llm")
PRISMATIC_FORMAT = "slotvla-prismatic-towers"
PRISMATIC_WEIGHTS = "model.safetensors"

# keys of a tower's transformers config kept in EncoderConfig (shapes for accounting and checks)
_TOWER_KEYS = ("hidden_size", "intermediate_size", "mlp_ratio", "num_hidden_layers", "num_attention_heads",
               "patch_size", "image_size")

# (resolved folder, every file's name, size and mtime) -> digest: hash a 14 GB folder once per process
_DIGESTS: dict[tuple, str] = {}


class BaseModelError(ValueError):
    """A base folder that is missing, malformed or not the one a checkpoint was trained on."""


def _files(folder: Path) -> list[Path]:
    """Every regular file under folder, in a fixed order, skipping hidden entries (.git, .cache)."""
    hidden = lambda p: any(part.startswith(".") for part in p.relative_to(folder).parts)  # noqa: E731
    return sorted(p for p in folder.rglob("*") if p.is_file() and not hidden(p))


def folder_digest(path: str | Path) -> str:
    """'sha256:<hex>' over the relative name and sha256 of every file in the folder."""
    folder = Path(path).resolve()
    if not folder.is_dir():
        raise BaseModelError(f"base folder {path} does not exist or is not a directory")
    files = _files(folder)
    stamp = (str(folder), tuple((str(p.relative_to(folder)), p.stat().st_size, p.stat().st_mtime_ns) for p in files))
    if stamp in _DIGESTS:
        return _DIGESTS[stamp]
    total = hashlib.sha256()
    for p in files:
        h = hashlib.sha256()
        with open(p, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 22), b""):
                h.update(chunk)
        total.update(f"{p.relative_to(folder).as_posix()}\0{h.hexdigest()}\n".encode())
    digest = "sha256:" + total.hexdigest()
    _DIGESTS[stamp] = digest
    return digest


def check_roles(bases: dict[str, Any]) -> list[str]:
    """Problems with the shape of a `bases` mapping (roles, entries), as sentences; [] when fine."""
    problems = []
    unknown = sorted(set(bases) - set(ROLES))
    if unknown:
        problems.append(f"bases has unknown roles {unknown}, expected some of {list(ROLES)}")
    if "vision" in bases and ({"dino", "siglip"} & set(bases)):
        problems.append("bases: give the fused 'vision' folder or 'dino' + 'siglip', not both")
    if ("dino" in bases) != ("siglip" in bases):
        problems.append("bases: 'dino' and 'siglip' go together (or give one fused 'vision' folder)")
    for role, entry in bases.items():
        if not isinstance(entry, dict) or not isinstance(entry.get("path"), str) or "digest" not in entry:
            problems.append(f"bases[{role!r}] is {entry!r}, expected {{'path': folder, 'digest': 'sha256:...'}}")
    return problems


def pin(paths: dict[str, str | Path | None]) -> dict[str, dict[str, str]]:
    """{role: folder} (None entries dropped) -> {role: {"path", "digest"}} with each folder hashed now."""
    return {role: {"path": str(Path(p).resolve()), "digest": folder_digest(p)} for role, p in paths.items() if p}


def verify(bases: dict[str, dict[str, str]]) -> None:
    """Raise BaseModelError naming the folder and the digest expected unless every base is present as pinned."""
    for role, entry in bases.items():
        path, expected = entry["path"], entry["digest"]
        if not Path(path).is_dir():
            raise BaseModelError(
                f"base model {role!r}: folder {path} is missing; expected the folder with content digest {expected}"
            )
        actual = folder_digest(path)
        if actual != expected:
            raise BaseModelError(
                f"base model {role!r}: folder {path} has content digest {actual}, expected {expected} "
                "(another or a modified model: the checkpoint was trained on top of the expected one)"
            )


def read_config(path: str | Path) -> dict[str, Any]:
    """A base folder's config.json as a dict, or BaseModelError naming the folder."""
    file = Path(path) / "config.json"
    if not file.is_file():
        raise BaseModelError(f"base folder {path} has no config.json; expected a transformers model folder")
    try:
        return json.loads(file.read_text())
    except json.JSONDecodeError as e:
        raise BaseModelError(f"base folder {path}: config.json is not valid JSON ({e})") from None


def tower_shape(raw: dict[str, Any]) -> dict[str, Any]:
    """The shape keys of a vision tower's config (a full SigLIP config: its vision_config)."""
    if raw.get("model_type") == "siglip" and "vision_config" in raw:
        raw = raw["vision_config"]
    return {k: raw[k] for k in _TOWER_KEYS if k in raw}


def tower_configs(bases: dict[str, dict[str, str]]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(dino, siglip) shape dicts read from the vision folders named in `bases`."""
    if "vision" in bases:
        raw = read_config(bases["vision"]["path"])
        if raw.get("format") != PRISMATIC_FORMAT:
            raise BaseModelError(
                f"base folder {bases['vision']['path']}: config.json format is {raw.get('format')!r}, "
                f"expected {PRISMATIC_FORMAT!r} (a fused Prismatic folder written by save_prismatic_folder)"
            )
        return tower_shape(raw["dino"]), tower_shape(raw["siglip"])
    return tower_shape(read_config(bases["dino"]["path"])), tower_shape(read_config(bases["siglip"]["path"]))


def save_prismatic_folder(dino: nn.Module, siglip: nn.Module, out: str | Path) -> Path:
    """Write a fused Prismatic folder: one config.json naming both towers' configs and one
    model.safetensors holding the Dinov2Model under "dino." and the SiglipVisionModel under "siglip."."""
    from safetensors.torch import save_file

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    state = {f"dino.{k}": v for k, v in dino.state_dict().items()}
    state.update({f"siglip.{k}": v for k, v in siglip.state_dict().items()})
    save_file({k: v.detach().contiguous().cpu() for k, v in state.items()}, str(out / PRISMATIC_WEIGHTS))
    config = {"format": PRISMATIC_FORMAT, "dino": dino.config.to_dict(), "siglip": siglip.config.to_dict()}
    (out / "config.json").write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
    return out


def load_towers(bases: dict[str, dict[str, str]], dtype: torch.dtype | None) -> tuple[nn.Module, nn.Module]:
    """(Dinov2Model, SiglipVisionModel) with pretrained weights from the folders in `bases`."""
    from transformers import Dinov2Config, Dinov2Model, SiglipVisionConfig, SiglipVisionModel

    if "vision" not in bases:
        kw = {"local_files_only": True, "dtype": dtype} if dtype is not None else {"local_files_only": True}
        dino = Dinov2Model.from_pretrained(bases["dino"]["path"], **kw)
        siglip = SiglipVisionModel.from_pretrained(bases["siglip"]["path"], **kw)
        return dino, siglip
    from safetensors.torch import load_file

    folder = Path(bases["vision"]["path"])
    raw = read_config(folder)
    dino, siglip = Dinov2Model(Dinov2Config(**raw["dino"])), SiglipVisionModel(SiglipVisionConfig(**raw["siglip"]))
    state = load_file(str(folder / PRISMATIC_WEIGHTS))
    for prefix, tower in (("dino.", dino), ("siglip.", siglip)):
        part = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
        missing, unexpected = tower.load_state_dict(part, strict=False)
        if missing or unexpected:
            raise BaseModelError(
                f"base folder {folder}: {PRISMATIC_WEIGHTS} does not fit its config under {prefix!r} "
                f"(missing {sorted(missing)[:3]}, unexpected {sorted(unexpected)[:3]})"
            )
    if dtype is not None:
        dino, siglip = dino.to(dtype), siglip.to(dtype)
    return dino, siglip


# words of OpenVLA's prompt and of LIBERO's instructions: the vocabulary of `write_random_bases`' tokenizer
_VOCAB = (
    "in : what action should the robot take to ? out put pick up place open close turn on off a and it of top "
    "left right front back bowl plate black white cream cheese ketchup basket alphabet soup tomato sauce "
    "butter milk orange juice wine bottle cabinet drawer middle bottom stove microwave mug book caddy box "
    "between next cookie ramekin wooden tray moka pot pan frying sink shelf rack red green blue yellow block"
)


def write_word_tokenizer(out: str | Path, vocab_size: int) -> None:
    """Save a small word-level tokenizer (BOS "<s>" first, like Llama-2's) that transformers loads offline."""
    from tokenizers import Tokenizer, models, normalizers, pre_tokenizers, processors
    from transformers import PreTrainedTokenizerFast

    specials = ["<unk>", "<s>", "</s>", "<pad>"]
    words = list(dict.fromkeys(_VOCAB.split(' ')))[: max(0, vocab_size - len(specials))]
    vocab = {w: i for i, w in enumerate(specials + words)}
    tok = Tokenizer(models.WordLevel(vocab=vocab, unk_token="<unk>"))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.post_processor = processors.TemplateProcessing(single="<s> $A", special_tokens=[("<s>", vocab["<s>"])])
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok, bos_token="<s>", eos_token="</s>", unk_token="<unk>", pad_token="<pad>"
    )
    fast.save_pretrained(str(out))


def write_random_bases(
    out: str | Path,
    dino_config: dict[str, Any],
    siglip_config: dict[str, Any],
    llm_config: dict[str, Any],
    fused: bool = False,
    dtype: torch.dtype = torch.float32,
    device: str | torch.device = "cpu",
) -> dict[str, str]:
    """Random-weight base folders of the given shapes under out/ -> {role: folder}.

    For tests (tiny configs) and the GPU check (the paper's shapes, when no pretrained folders are at
    hand): the folders are read exactly as pretrained ones are. `fused` writes one Prismatic "vision"
    folder instead of "dino" and "siglip"; the LM folder gets a word-level tokenizer.
    """
    from transformers import (
        AutoConfig,
        AutoModelForCausalLM,
        Dinov2Config,
        Dinov2Model,
        SiglipVisionConfig,
        SiglipVisionModel,
    )

    out = Path(out)
    with torch.device(device):
        dino = Dinov2Model(Dinov2Config(**dino_config)).to(dtype)
        siglip = SiglipVisionModel(SiglipVisionConfig(**siglip_config)).to(dtype)
    roles: dict[str, str] = {}
    if fused:
        roles["vision"] = str(save_prismatic_folder(dino, siglip, out / "vision"))
    else:
        dino.save_pretrained(str(out / "dino"))
        siglip.save_pretrained(str(out / "siglip"))
        roles["dino"], roles["siglip"] = str(out / "dino"), str(out / "siglip")
    del dino, siglip
    raw = dict(llm_config)
    with torch.device(device):
        lm = AutoModelForCausalLM.from_config(AutoConfig.for_model(raw.pop("model_type"), **raw)).to(dtype)
    lm.save_pretrained(str(out / "llm"))
    del lm
    write_word_tokenizer(out / "llm", llm_config["vocab_size"])
    roles["llm"] = str(out / "llm")
    return roles

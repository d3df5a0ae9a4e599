"""Visual encoder: camera images -> dense tokens V_t of shape (B, N, d) with a 2-D positional encoding."""

from __future__ import annotations

import math

import torch
from torch import nn

from slotvla.model.config import ModelConfig

# ImageNet statistics: both the conv stem and the pretrained towers expect normalised inputs.
_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


def sincos_2d(grid: int, dim: int) -> torch.Tensor:
    """Fixed 2-D sine-cosine position code, (grid * grid, dim), rows in raster order (y major)."""
    if dim % 4:
        raise ValueError(f"2-D sincos position code needs dim divisible by 4, got {dim}")
    quarter = dim // 4
    freqs = torch.exp(-math.log(10000.0) * torch.arange(quarter, dtype=torch.float32) / quarter)
    ys, xs = torch.meshgrid(
        torch.arange(grid, dtype=torch.float32), torch.arange(grid, dtype=torch.float32), indexing="ij"
    )
    y = ys.reshape(-1, 1) * freqs  # (N, dim/4)
    x = xs.reshape(-1, 1) * freqs
    return torch.cat([y.sin(), y.cos(), x.sin(), x.cos()], dim=1)


class ConvStem(nn.Module):
    """A small CNN: (B, 3, H, W) -> (B, grid * grid, d); the tiny preset's 128 px -> 16 x 16.

    A patchify convolution (kernel = stride) to 2 * grid, one stride-2 stage to grid, then one stage at
    grid resolution: about 30 M multiply-accumulates per 128 px frame, so that on a CPU the policy
    stays cheap next to the simulator's rendering.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        grid = cfg.encoder.grid
        if cfg.image_size % (2 * grid):
            raise ValueError(f"conv encoder: image_size {cfg.image_size} must be a multiple of 2 * grid ({2 * grid})")
        if len(cfg.encoder.conv_channels) != 3:
            raise ValueError(f"conv encoder: conv_channels needs 3 widths, got {cfg.encoder.conv_channels}")
        patch = cfg.image_size // (2 * grid)
        c0, c1, c2 = cfg.encoder.conv_channels
        self.body = nn.Sequential(
            nn.Conv2d(3, c0, patch, stride=patch),  # (B, c0, 2 grid, 2 grid)
            nn.GroupNorm(8, c0),
            nn.GELU(),
            nn.Conv2d(c0, c1, 3, stride=2, padding=1),  # (B, c1, grid, grid)
            nn.GroupNorm(8, c1),
            nn.GELU(),
            nn.Conv2d(c1, c2, 3, padding=1),  # (B, c2, grid, grid)
            nn.GroupNorm(8, c2),
            nn.GELU(),
        )
        self.proj = nn.Conv2d(c2, cfg.d_model, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feat = self.proj(self.body(x))  # (B, d, grid, grid)
        return feat.flatten(2).transpose(1, 2)  # (B, N, d)


class PrismaticTowers(nn.Module):
    """OpenVLA's fused vision backbone: DINOv2 and SigLIP patch features concatenated, then projected.

    Pretrained from the "vision" (fused) or "dino" + "siglip" folders of `cfg.bases` (see bases.py),
    else built from the configs with random weights (the paper preset on the meta device, to count
    FLOPs). The towers are frozen bases: only `proj` and what follows it learn.
    """

    def __init__(self, cfg: ModelConfig, base_dtype: torch.dtype | None = None):
        super().__init__()
        from transformers import Dinov2Config, Dinov2Model, SiglipVisionConfig, SiglipVisionModel

        bases = cfg.bases or {}
        if {"vision", "dino", "siglip"} & set(bases):
            from slotvla.model.bases import load_towers

            self.dino, self.siglip = load_towers(bases, base_dtype)
        else:
            self.dino = Dinov2Model(Dinov2Config(**cfg.encoder.dino_config))
            self.siglip = SiglipVisionModel(SiglipVisionConfig(**cfg.encoder.siglip_config))
            if base_dtype is not None:
                self.dino, self.siglip = self.dino.to(base_dtype), self.siglip.to(base_dtype)
        sig = self.siglip.config
        if sig.image_size != cfg.image_size or sig.image_size // sig.patch_size != cfg.encoder.grid:
            raise ValueError(
                f"prismatic encoder: SigLIP is {sig.image_size} px with patch {sig.patch_size}, the config expects "
                f"{cfg.image_size} px on a {cfg.encoder.grid} x {cfg.encoder.grid} grid"
            )
        self.dino.requires_grad_(False)
        self.siglip.requires_grad_(False)
        width = self.dino.config.hidden_size + sig.hidden_size
        self.proj = nn.Linear(width, cfg.d_model)

    def towers(self) -> list[nn.Module]:
        """The frozen pretrained towers (kept in eval mode while training)."""
        return [self.dino, self.siglip]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.to(self.siglip.dtype)  # the towers may be bf16 (GPU) while the images are float32
        dino = self.dino(pixel_values=x).last_hidden_state[:, 1:]  # drop CLS: (B, N, 1024)
        sig = self.siglip(pixel_values=x).last_hidden_state  # (B, N, 1152)
        feat = torch.cat([dino, sig], dim=-1)
        return self.proj(feat.to(self.proj.weight.dtype))  # (B, N, d)


class VisualEncoder(nn.Module):
    """(B, n_cameras, 3, H, W) float in [0, 1] -> V_t (B, n_cameras * grid^2, d)."""

    def __init__(self, cfg: ModelConfig, base_dtype: torch.dtype | None = None):
        super().__init__()
        self.cfg = cfg
        self.backbone = ConvStem(cfg) if cfg.encoder.kind == "conv" else PrismaticTowers(cfg, base_dtype)
        self.register_buffer("pos", sincos_2d(cfg.encoder.grid, cfg.d_model), persistent=False)
        self.camera_embed = nn.Parameter(torch.zeros(len(cfg.cameras), cfg.d_model))
        self.register_buffer("mean", torch.tensor(_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_STD).view(1, 3, 1, 1), persistent=False)
        self.norm = nn.LayerNorm(cfg.d_model)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b, n_cam = images.shape[:2]
        x = (images.flatten(0, 1) - self.mean) / self.std  # (B * n_cam, 3, H, W)
        tokens = self.backbone(x) + self.pos  # (B * n_cam, N_cam, d)
        tokens = tokens.view(b, n_cam, -1, self.cfg.d_model) + self.camera_embed[None, :, None]
        return self.norm(tokens.flatten(1, 2))  # (B, N, d)

"""Two-stage SlotVLA training (paper section "Objective Functions"): matcher, losses, trainer, CLI."""

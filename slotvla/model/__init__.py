"""Model-side: SlotVLA network modules (torch)."""

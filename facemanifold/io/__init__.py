"""File formats: atomic writes, ground truth, models. No Blender here."""

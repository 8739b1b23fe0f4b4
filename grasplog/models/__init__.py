"""Weights shipped with grasplog (data only; see MODELS.md and models.json)."""

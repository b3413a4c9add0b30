"""Mitsuba: variant selection and the exact ground-truth ray-cast pass."""

"""Synthetic test data with known truth: rendered phone videos of a fan, analytic signals.

Modules: ``video`` (config, presets, render, truth), ``appearance`` (the family
of looks: seeded random draws and named presets), ``scene`` (the drawing),
``profiles`` (speed profiles), ``writer`` (H.264/HEVC, VFR), ``signals``
(accelerometer and tacho signals for order tracking), and ``warp``: a second
renderer that shares none of that code (any picture's disc turned with exact
rotational blur and rolling shutter, through the encoders' own colour
conversion), for checking the trackers on footage the first one did not make.
"""

from .._lazy import lazy_names

# public name -> submodule; loaded on first use so that importing one submodule
# (e.g. a pool worker importing the chunk task) does not import the rest
_PUBLIC = {
    "SynthConfig": "video",
    "preset": "video",
    "render_video": "video",
    "render_frame": "video",
    "read_truth": "video",
    "SynthTruth": "video",
    "Appearance": "appearance",
    "random_appearance": "appearance",
    "appearance_preset": "appearance",
    "appearance_config": "appearance",
    "SpeedProfile": "profiles",
    "make_profile": "profiles",
    "synth_signal": "signals",
    "render_tacho": "signals",
}

__all__ = sorted(_PUBLIC)


__getattr__, __dir__ = lazy_names(__name__, _PUBLIC, globals())

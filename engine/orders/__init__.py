"""Computed order tracking: speed sources, angle-domain resampling, order spectra.

Modules: ``speed`` (IAS result, tacho, rpm profile -> shaft angle), ``resample``,
``spectrum`` (segments, maps, fixed lines, tracks, TSA), ``analysis`` (the pipeline),
``conditioning`` (calibration, detrend, high-pass, dB), ``waveform`` (order waveforms),
``io`` (signal files: text tables, WAV, NPY, .mat, HDF5, TDMS, UFF), ``models`` (the contract).
"""

from .._lazy import lazy_names

# public name -> submodule; loaded on first use so that importing one submodule
# (e.g. a pool worker importing the chunk task) does not import the rest
_PUBLIC = {
    "order_spectrum": "analysis",
    "analyse_orders": "analysis",
    "shaft_from_params": "analysis",
    "OrderAnalysis": "analysis",
    "ShaftAngle": "speed",
    "shaft_from_speed": "speed",
    "shaft_from_track_result": "speed",
    "shaft_from_tacho": "speed",
    "shaft_from_pulses": "speed",
    "speed_samples": "speed",
    "resample_to_angle": "resample",
    "AngleSignal": "resample",
    "read_signal": "io",
    "read_table": "io",
    "read_rpm_profile": "io",
    "read_speed_profile": "io",
    "read_pulse_times": "io",
    "read_signal_file": "io",
    "signal_channel": "io",
    "order_waveform": "waveform",
    "OrderWaveform": "waveform",
    "parse_sensitivity": "conditioning",
    "condition_signal": "conditioning",
    "OrderParams": "models",
    "OrderSpectrumResult": "models",
}

__all__ = sorted(_PUBLIC)


__getattr__, __dir__ = lazy_names(__name__, _PUBLIC, globals())

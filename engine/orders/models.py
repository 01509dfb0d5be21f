"""Pydantic models of the order-tracking contract (parameters and result).

One :class:`OrderParams` serves the CLI (``ordertrack orders``) and the HTTP
API (``POST /v1/order-spectra``); :class:`OrderSpectrumResult` is the JSON the
CLI writes and the API returns. Field names are a contract.

Orders are cycles per shaft revolution; speeds are rev/s of the analysed
shaft (after the gear ``ratio``); times are on the signal (accelerometer)
clock.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    WithJsonSchema,
    field_validator,
    model_serializer,
    model_validator,
)


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _check_column(v: int | str) -> int | str:
    # one validator for both forms, so that an error is reported at the field, not at a union member
    if isinstance(v, int) and v < 0:
        raise ValueError(f"{v}: a column is a 0-based index (>= 0) or a name")
    if isinstance(v, str) and not (0 < len(v.strip()) <= 256):
        raise ValueError("a column name has 1 to 256 characters")
    return v


#: A column of the signal file: a 0-based index, or a name (the header's, a .mat variable's, an
#: HDF5 dataset's path, a TDMS ``group/channel``, a UFF ID line); a string of digits is an index.
def _not_bool(v):
    if isinstance(v, bool):  # JSON true would otherwise be column 1
        raise ValueError("a column is a 0-based index or a name, not a boolean")
    return v


Column = Annotated[
    int | str,
    BeforeValidator(_not_bool),
    AfterValidator(_check_column),
    WithJsonSchema({"anyOf": [{"type": "integer", "minimum": 0},
                              {"type": "string", "minLength": 1, "maxLength": 256}]}),
]


class IasSpeed(_Model):
    """Speed from a video tracking result (its ``ias`` series).

    The API passes ``job_id`` of a finished video job (the service loads its
    ``TrackResult``); the CLI passes ``path`` to a result JSON file. A server
    must not accept ``path`` from a client.
    """

    job_id: str | None = None
    path: str | None = None
    time_offset_s: float = Field(0.0, allow_inf_nan=False, description="t_acc = t_video + time_offset_s")

    @model_validator(mode="after")
    def _one(self) -> "IasSpeed":
        if (self.job_id is None) == (self.path is None):
            raise ValueError("give exactly one of job_id or path")
        return self


class ProfileSpeed(_Model):
    """An explicit speed profile: times and speeds (rev/s or rpm)."""

    t_s: list[float] = Field(min_length=2)
    rev_per_s: list[float] | None = None
    rpm: list[float] | None = None
    time_offset_s: float = Field(0.0, allow_inf_nan=False, description="added to t_s to reach the signal clock")

    @model_validator(mode="after")
    def _one(self) -> "ProfileSpeed":
        v = self.rev_per_s if self.rpm is None else self.rpm
        if (self.rev_per_s is None) == (self.rpm is None):
            raise ValueError("give exactly one of rev_per_s or rpm")
        if len(v) != len(self.t_s):
            raise ValueError(f"t_s has {len(self.t_s)} samples but the speed has {len(v)}")
        return self

    def speed_rev_per_s(self) -> list[float]:
        return self.rev_per_s if self.rpm is None else [r / 60.0 for r in self.rpm]


class TachoSpeed(_Model):
    """A tacho pulse signal in a column of the signal file (or array)."""

    tacho_column: Column = Field(description="the tacho signal's column: 0-based index or name")
    pulses_per_rev: int = Field(1, ge=1, le=100000, description="pulses per revolution; a wheel with missing "
                                "teeth counts them too (60 for a 60-2 wheel)")
    missing_teeth: int = Field(0, ge=0, le=1000, description="teeth missing in a row at the wheel's reference "
                               "mark (2 for 60-2); 0: none. The gap is found once per revolution and is angle 0")
    trigger: float | None = Field(None, allow_inf_nan=False, description="trigger level; default mid-range")
    hysteresis: float | None = Field(None, ge=0, allow_inf_nan=False,
                                     description="full hysteresis width; default 20 % of the range")
    smooth_pulses: int | None = Field(
        None, ge=0, description="LSQ spline knot every m pulses; default max(4, pulses_per_rev); 0: interpolate exactly"
    )


class PulseTimesSpeed(_Model):
    """Tacho pulse (event) times, s, as wind-turbine and test-rig records store them."""

    pulse_times_s: list[float] = Field(min_length=4, description="pulse times, s, strictly increasing")
    pulses_per_rev: int = Field(1, ge=1, le=100000, description="pulses per revolution (missing teeth included)")
    missing_teeth: int = Field(0, ge=0, le=1000, description="teeth missing at the reference mark (2 for 60-2)")
    smooth_pulses: int | None = Field(
        None, ge=0, description="LSQ spline knot every m pulses; default max(4, pulses_per_rev); 0: interpolate exactly"
    )
    time_offset_s: float = Field(0.0, allow_inf_nan=False,
                                 description="added to the pulse times to reach the signal clock")


SpeedSpec = IasSpeed | ProfileSpeed | TachoSpeed | PulseTimesSpeed


class OrderParams(_Model):
    """Parameters of one order analysis (CLI flags, API request body). Every number is finite
    (NaN and infinity are refused, as JSON cannot carry them)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    fs: float | None = Field(None, gt=0, description="sample rate, Hz; from the file when it has one (WAV)")
    column: Column = Field(
        0, description="the signal's column: 0-based index or name. Left out: the first column that is neither "
        "the time column nor the tacho column (column 0 of a file without either)"
    )
    columns: list[Column] | None = Field(
        None, min_length=1, max_length=64, description="several signal columns analysed in one run (same sample "
        "rate and length): the result's top-level spectrum is the first's, ``channels`` has one per column, keyed "
        "by its name (its index for a file without names); instead of column"
    )
    time_column: Column | None = Field(
        None, description="the column of sample times, s (it gives fs and the time of sample 0; never analysed); "
        "default: a column named t, time, time_s, t_s, Time [ms] ..."
    )
    speed: SpeedSpec | None = Field(None, description="speed source; the core function takes a ShaftAngle instead")
    ratio: float = Field(1.0, gt=0, description="source shaft to analysed shaft speed ratio")
    max_order: float = Field(20.0, gt=0, le=5000, description="highest order analysed (clamped to what fs allows)")
    resolution: float | None = Field(
        None, gt=0, description="requested order resolution (1 / revolutions per segment); default 0.01 or what the length allows"
    )
    samples_per_rev: int | None = Field(None, ge=8, le=100000, description="angle-domain rate; default 2.56 x max_order")
    window: str = Field(
        "flattop", description="segment window: flattop, hann, rect or any scipy.signal.get_window name, its "
        "parameters after colons (kaiser:8.6, chebwin:100, tukey:0.25)"
    )
    amplitude: Literal["rms", "peak", "power"] = "rms"
    overlap: float = Field(0.5, ge=0.0, lt=1.0, description="segment overlap fraction (hop rounded to whole revolutions)")
    interpolation: Literal["cubic", "linear", "sinc"] = "cubic"
    min_rev_per_s: float | None = Field(
        None, gt=0, description="speeds at or below this are skipped (default 2 % of the peak speed)"
    )
    map: bool = Field(False, description="also compute the rpm-order map")
    map_resolution: float = Field(0.125, gt=0, le=1, description="order resolution of the map's short segments")
    map_bins: int = Field(40, ge=1, le=2000, description="number of speed bins of the map")
    track_orders: list[float] | None = Field(
        None, description="orders to track (amplitude and phase) versus speed and versus time, on the map's segments"
    )
    tsa: bool = Field(False, description="also return the time-synchronous average over revolutions")
    average: Literal["rms", "peak-hold"] = Field(
        "rms", description="how the segments within one speed bin (maps, tracks vs speed) or one time window "
        "(tracks vs time with track_time_step_s) combine: rms (mean power; phase of the coherent mean) or "
        "peak-hold (the largest; the phase of the segment holding it). The order spectrum itself is always the "
        "rms (Welch) average"
    )
    map_rpm_step: float | None = Field(
        None, gt=0, le=1e6, description="speed bins of the maps and the tracks vs speed this many rpm wide, on "
        "multiples of it (an rpm window; only the occupied ones are listed); instead of map_bins. At most 2000 "
        "bins over the analysed speeds: a finer step is refused"
    )
    track_time_step_s: float | None = Field(
        None, gt=0, le=1e6, description="tracks vs time: combine the segments within windows of this many seconds "
        "(as average says); default: one point per segment. At most 1,000,000 windows over the analysed time"
    )
    freq_map: bool = Field(False, description="also compute the rpm-frequency (Campbell) map, as MATLAB's rpmfreqmap")
    freq_resolution_hz: float | None = Field(
        None, gt=0, description="frequency resolution of the rpm-frequency map, Hz (segments of fs / resolution "
        "samples); default 16 / the longest analysed span's duration (about 30 segments at 50 % overlap)"
    )
    freq_max_hz: float | None = Field(
        None, gt=0, description="highest frequency of the rpm-frequency map, Hz; default max_order_used x the top "
        "speed (the analysed orders' band), or 1.25 x the highest fixed_hz when higher; at most fs / 2"
    )
    fixed_hz: list[Annotated[float, Field(gt=0)]] | None = Field(
        None, max_length=32, description="fixed-frequency lines (resonances such as a 46 Hz plate mode), Hz: their "
        "ridges are looked for on the rpm-frequency map (within 3 bins or 5 %) and listed in its fixed_lines; "
        "implies freq_map"
    )
    db_ref: float | None = Field(
        None, gt=0, description="amplitudes (spectrum, maps, tracks) in dB re this reference, in the signal's "
        "(calibrated) units: 20 log10(a / db_ref) (power: 10 log10(p / db_ref^2)); default: linear"
    )
    sensitivity: str | None = Field(
        None, max_length=64, description="transducer sensitivity, e.g. 100mV/g or 10.2 mV/(m/s^2): the signal "
        "(in volts) is divided by it and the result is in the unit after the slash (the result's units). V, mV, uV "
        "or µV, case-sensitive"
    )
    detrend: Literal["none", "constant", "linear"] = Field(
        "none", description="remove the signal's mean (constant) or least-squares line (linear) before the analysis"
    )
    highpass_hz: float | None = Field(
        None, gt=0, description="zero-phase high-pass before the analysis, Hz: Butterworth order 4 forward and "
        "backward (phases unchanged), -6 dB at highpass_hz, within 0.4 % above twice it"
    )
    waveform_bandwidth: float = Field(
        0.5, gt=0, le=10, description="full width of the band kept around each waveform order, orders: "
        "modulations up to a quarter of it pass, content three quarters of it away is attenuated 80 dB"
    )
    waveform_orders: list[Annotated[float, Field(gt=0, allow_inf_nan=False)]] | None = Field(
        None, max_length=32, description="orders to reconstruct as time-domain waveforms (as MATLAB's "
        "orderwaveform): t_s and one column per order in the waveform table; each at least 3/4 of "
        "waveform_bandwidth (the demodulation low-pass must keep DC and the order's image out) and at most "
        "max_order (and max_order_used, which the job checks)"
    )

    @model_validator(mode="after")
    def _column_or_columns(self) -> "OrderParams":
        if self.columns is not None and "column" in self.model_fields_set:
            raise ValueError("give column or columns, not both")
        return self

    @field_validator("waveform_orders")
    @classmethod
    def _waveform_orders(cls, v: list[float] | None, info) -> list[float] | None:
        # waveform_bandwidth and max_order come first, so they are checked already (absent: invalid)
        bw, top = info.data.get("waveform_bandwidth"), info.data.get("max_order")
        for o in v or ():
            if bw is not None and o < 0.75 * bw:
                raise ValueError(f"order {o:g} is closer to 0 than 3/4 of the waveform bandwidth {bw:g}: lower "
                                 "waveform_bandwidth or leave the order out")
            if top is not None and o > top:
                raise ValueError(f"order {o:g} is above max_order {top:g}")
        return v

    @field_validator("sensitivity")
    @classmethod
    def _sensitivity(cls, v: str | None) -> str | None:
        if v is None:
            return v
        from engine.orders.conditioning import sensitivity_text

        try:
            return sensitivity_text(v)
        except ValueError as exc:
            raise ValueError(str(exc).removeprefix("sensitivity: ")) from None

    @model_serializer(mode="wrap")
    def _unset_column(self, handler):
        # "column" left out means "the first signal column", not 0: keep it out of the dump so that
        # the job the service stores and re-reads means the same as the request
        data = handler(self)
        if "column" not in self.model_fields_set and isinstance(data, dict):
            data.pop("column", None)
        return data

    @field_validator("window")
    @classmethod
    def _window(cls, v: str) -> str:
        from engine.orders.spectrum import window_name  # local: scipy.signal only when a window is checked

        try:
            return window_name(v)
        except ValueError as exc:  # BadParameter; pydantic names the field itself
            raise ValueError(str(exc).removeprefix("window: ")) from None


class OrderMap(_Model):
    """rpm-order map; ``amplitude[i][j]`` is order ``orders[i]`` at speed
    ``rev_per_s[j]`` (rows orders, columns speeds, as MATLAB's rpmordermap)."""

    orders: list[float]
    rev_per_s: list[float]
    amplitude: list[list[float]]


class OrderTracksVsTime(_Model):
    """Order tracks segment by segment: ``amplitude[i][j]`` and ``phase_deg[i][j]`` are order
    ``orders[i]`` (of :class:`OrderTracks`) in the map segment centred at ``t_s[j]``, where the
    speed is ``rev_per_s[j]`` (as MATLAB's ``ordertrack``, with phase)."""

    t_s: list[float] = Field(description="time of each segment's middle (in angle), s (signal clock)")
    rev_per_s: list[float] = Field(description="speed at t_s, rev/s")
    amplitude: list[list[float]]
    phase_deg: list[list[float | None]] = Field(
        description="cosine phase relative to shaft angle 0, degrees in (-180, 180]; null where the order is "
        "under the segment's floor"
    )


class OrderTracks(_Model):
    """``amplitude[i][j]`` and ``phase_deg[i][j]``: order ``orders[i]`` at speed ``rev_per_s[j]``
    (the map's speed bins); ``vs_time``: the same orders segment by segment."""

    orders: list[float]
    rev_per_s: list[float]
    amplitude: list[list[float]]
    phase_deg: list[list[float | None]] = Field(
        default_factory=list,
        description="cosine phase relative to shaft angle 0 of the coherent average within each speed bin, degrees "
        "in (-180, 180]; null where it means nothing (under the floor, or the segments disagree)",
    )
    vs_time: OrderTracksVsTime | None = None


class FixedLine(_Model):
    """A fixed-frequency ridge of the rpm-frequency map (a resonance, an electrical line): there at
    every speed, unlike an order."""

    stated_hz: float | None = Field(description="the frequency stated in fixed_hz, Hz; null: found without "
                                    "being stated")
    freq_hz: float | None = Field(description="the ridge's frequency (a bin of the map), Hz; null: no ridge "
                                  "stands clear near the stated frequency, or the one there moves with the speed (an order; see "
                                  "warnings). The centroid of the ridge's bins within 3 dB of its peak")
    prominence_db: float | None = Field(
        description="how far the ridge (the lower quartile over the speed bins of each frequency's power) rises "
        "above the higher of the lowest points on either side within 8 main-lobe widths, dB; a line is stated as "
        "found from 10 dB, listed unasked from 20 dB; null: no peak near the stated frequency")
    amplitude: list[float] = Field(default_factory=list, description="along the ridge, per speed bin of the map "
                                   "(its rev_per_s), in the result's amplitude unit; empty when not found")


class FrequencyMap(_Model):
    """rpm-frequency (Campbell) map: ``amplitude[i][j]`` is frequency ``freq_hz[i]`` at speed
    ``rev_per_s[j]`` (rows frequencies, columns speeds, as MATLAB's rpmfreqmap). Orders are the
    lines through the origin (f = order x rev_per_s), fixed-frequency lines the horizontal ones."""

    freq_hz: list[float]
    rev_per_s: list[float]
    amplitude: list[list[float]]
    resolution_hz: float = Field(description="bin spacing, Hz (fs / segment samples)")
    segments: int = Field(description="time segments combined into the map")
    fixed_lines: list[FixedLine] = Field(default_factory=list, description="the stated fixed_hz lines (in that "
                                         "order), then up to 5 found without being stated (prominence from 20 "
                                         "dB), largest first. A ridge is a line only where its peak stays at one "
                                         "frequency over the speed bins (an order's moves with the speed)")


class Tsa(_Model):
    """Time-synchronous average: one revolution, ``x[k]`` at angle k / samples_per_rev rev."""

    samples_per_rev: int
    revolutions: int
    x: list[float]


class _WithoutAbsent(_Model):
    """A result whose optional parts (map, tracks, tsa, channels) are left out of its JSON when absent."""

    @model_serializer(mode="wrap")
    def _drop_absent(self, handler):
        data = handler(self)
        for k in ("map", "freq_map", "tracks", "tsa", "channels"):
            if data.get(k, 0) is None:
                del data[k]
        return data


class ChannelSpectrum(_WithoutAbsent):
    """The spectrum of one channel of a several-channel run, on the result's ``orders`` (the same
    shaft, segments and window as the top-level spectrum, which is the first channel's)."""

    column: int = Field(description="its 0-based column in the file")
    amplitude: list[float]
    phase_deg: list[float | None] = Field(default_factory=list, description="as the result's phase_deg")
    map: OrderMap | None = None
    freq_map: FrequencyMap | None = None
    tracks: OrderTracks | None = None
    tsa: Tsa | None = None


class OrderSpectrumResult(_WithoutAbsent):
    """Result of an order analysis. ``map``, ``freq_map``, ``tracks``, ``tsa`` and ``channels``
    appear only when asked for. Amplitudes are in ``amplitude_unit`` (``units``, linear or dB re
    ``db_ref``); phases are unaffected by either.

    ``amplitude`` is the power (Welch) average of the segments: everything
    in the bin, locked to the shaft or not. ``phase_deg`` comes from their
    complex average, the phase of ``A cos(2 pi o theta + phi)`` being phi
    (theta the shaft angle in rev): exact for orders on a bin (choose
    ``resolution`` so that the orders of interest are), read at an order's
    peak."""

    orders: list[float]
    amplitude: list[float]
    amplitude_kind: Literal["rms", "peak", "power"]
    window: str = Field(description="the segment window (a scipy.signal.get_window name; parameters after colons)")
    resolution_orders: float = Field(description="achieved bin spacing, orders (1 / revolutions per segment)")
    samples_per_rev: int
    revolutions: float = Field(description="revolutions analysed")
    speed_source: str = Field(description="profile, ias or tacho (a tacho column or tacho pulse times)")
    meta: dict[str, Any] = Field(default_factory=dict)
    phase_deg: list[float | None] = Field(
        default_factory=list,
        description="per order bin: cosine phase relative to shaft angle 0 (the speed source's zero) of the "
        "coherent (complex) average of the segments, degrees in (-180, 180]; null where it means nothing (the bin "
        "is under the spectrum's floor, or the segments disagree on it)",
    )
    max_order_used: float | None = Field(
        None, description="highest order analysed: max_order, or less when fs does not allow it (see warnings)"
    )
    warnings: list[str] = Field(default_factory=list, description="what was changed or is doubtful, one line each")
    units: str | None = Field(None, description="the engineering unit of the amplitudes (from sensitivity); "
                              "null: the signal's own units")
    amplitude_scale: Literal["linear", "db"] = Field("linear", description="linear, or dB re db_ref")
    db_ref: float | None = Field(None, description="the dB reference, in units (amplitude_scale db)")
    amplitude_unit: str = Field("signal units rms", description="the amplitudes' unit in words, e.g. 'g rms', "
                                "'dB re 1e-06 g rms'")
    map: OrderMap | None = None
    freq_map: FrequencyMap | None = None
    tracks: OrderTracks | None = None
    tsa: Tsa | None = None
    channels: dict[str, ChannelSpectrum] | None = Field(
        None, description="several columns analysed (params columns): each one's spectrum, keyed by its name "
        "(its index for a file without names), in the order given; the top-level spectrum is the first's"
    )

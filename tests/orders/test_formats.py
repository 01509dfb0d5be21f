"""Signal files in every supported format, speed inputs by name, and bad inputs (issue 15, items 5-6).

Each file is written from one synthetic run-up (engine.synth.signals: orders 1, 2.5 and 7.3 with
amplitudes 1, 0.5 and 0.2, a 1/rev tacho rendered from the true angle); reading it back and
analysing it must give those amplitudes, whatever the format, with the sample rate taken from the
file (its header, its time column, wf_increment, the abscissa increment, an fs variable).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from engine.errors import BadParameter, InputError, MissingParameter
from engine.orders.analysis import analyse_orders, shaft_from_params, shaft_from_pulses, shaft_from_tacho
from engine.orders.io import (
    column_index,
    read_pulse_times,
    read_signal_file,
    read_speed_profile,
    read_table,
    signal_channel,
    split_file_column,
)
from engine.orders.models import OrderParams, TachoSpeed
from engine.orders.speed import speed_samples
from engine.synth.signals import DEFAULT_ORDERS, Profile, profile, render_tacho, synth_signal

FS = 8000.0
DURATION_S = 5.0
RMS = 1 / np.sqrt(2)


# --- the synthetic record and its files ---------------------------------------------------------


def record(t0_s: float = 0.0):
    """(t_s, acc, tacho, prof): the run-up 10 -> 50 rev/s over 5 s, sample 0 at ``t0_s`` (the
    angle is that of t - t0)."""
    prof = profile("runup", DURATION_S)
    t, acc = synth_signal(prof, FS, fixed_hz=400.0, noise_rms=0.01, seed=5)
    tacho, _ = render_tacho(prof, FS, pulses_per_rev=1, seed=5)
    return t + t0_s, acc, tacho, prof


def write_text(path, t, acc, tacho, *, delim=",", decimal_comma=False, trailing="", header=True,
               time_name="t"):
    rows = [f"{a:.9g}{delim}{b:.9g}{delim}{c:.9g}" for a, b, c in zip(t, acc, tacho)]
    text = "\n".join(r + trailing for r in rows)
    if decimal_comma:
        text = text.replace(".", ",")
    head = f"{time_name}{delim}acc{delim}tacho{trailing}\n" if header else ""
    path.write_text(head + text + "\n")


def write_mat(path, t, acc, tacho):
    from scipy.io import savemat

    savemat(path, {"acc": acc, "tacho": tacho, "fs": FS, "title": "run-up"})


def write_mat_time_vector(path, t, acc, tacho):
    """No fs variable: a time vector t gives it."""
    from scipy.io import savemat

    savemat(path, {"t": t, "acc": acc, "tacho": tacho})


def write_mat_struct(path, t, acc, tacho):
    from scipy.io import savemat

    savemat(path, {"rec": {"acc": acc, "tacho": tacho, "fs": FS}, "note": "struct"})


def write_mat_matrix(path, t, acc, tacho):
    """One matrix variable, samples x channels: its columns are data[0], data[1]."""
    from scipy.io import savemat

    savemat(path, {"data": np.c_[acc, tacho], "Fs": FS})


def write_mat73(path, t, acc, tacho):
    """A MATLAB v7.3 file: HDF5 behind a 512-byte MATLAB header, arrays transposed (1 x n)."""
    h5py = pytest.importorskip("h5py")
    with h5py.File(path, "w", userblock_size=512) as f:
        for name, v in (("acc", acc), ("tacho", tacho)):
            f[name] = v[None, :]
            f[name].attrs["MATLAB_class"] = np.bytes_("double")
        f["fs"] = np.array([[FS]])
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, HDF5 schema 1.00 .".ljust(116) + b"\0" * 8 + b"\0\x02IM")


def write_hdf5(path, t, acc, tacho):
    h5py = pytest.importorskip("h5py")
    with h5py.File(path, "w") as f:
        f.attrs["sample_rate"] = FS
        g = f.create_group("run1")
        g["acc"] = acc
        g["tacho"] = tacho


def write_wav(path, t, acc, tacho):
    from scipy.io import wavfile

    wavfile.write(path, int(FS), np.c_[acc, tacho].astype(np.float32))


def write_tdms(path, t, acc, tacho):
    nptdms = pytest.importorskip("nptdms")
    props = {"wf_increment": 1.0 / FS, "wf_start_offset": 0.0}
    with nptdms.TdmsWriter(str(path)) as w:
        w.write_segment([nptdms.ChannelObject("rig", "acc", acc, properties=props),
                         nptdms.ChannelObject("rig", "tacho", tacho, properties=props)])


def write_uff(path, t, acc, tacho):
    pyuff = pytest.importorskip("pyuff")
    sets = [pyuff.prepare_58(binary=0, func_type=1, rsp_node=node, rsp_dir=3, ref_node=0, ref_dir=0, data=x,
                             x=t, id1=name, rsp_ent_name=name, ref_ent_name="ref", abscissa_spacing=1,
                             abscissa_spec_data_type=17, ordinate_spec_data_type=12, orddenom_spec_data_type=13)
            for node, (name, x) in enumerate((("acc", acc), ("tacho", tacho)), start=1)]
    pyuff.UFF(str(path)).write_sets(sets, "add")


#: format -> (file name, writer, signal column, tacho column, where fs comes from)
FORMATS = {
    "csv_header_time": ("rec.csv", write_text, "acc", "tacho", "time column 't'"),
    "csv_decimal_comma": ("rec.csv", lambda p, *a: write_text(p, *a, delim=";", decimal_comma=True, trailing=";"),
                          "acc", "tacho", "time column 't'"),
    "tsv_time_ms": ("rec.tsv", lambda p, t, *a: write_text(p, t * 1e3, *a, delim="\t", time_name="Time [ms]"),
                    "acc", "tacho", "time column 'Time [ms]'"),
    "mat_v5": ("rec.mat", write_mat, "acc", "tacho", "variable 'fs'"),
    "mat_time_vector": ("rec.mat", write_mat_time_vector, "acc", "tacho", "time column 't'"),
    "mat_struct": ("rec.mat", write_mat_struct, "rec.acc", "rec.tacho", "variable 'rec.fs'"),
    "mat_matrix": ("rec.mat", write_mat_matrix, "data[0]", "data[1]", "variable 'Fs'"),
    "mat_v73": ("rec.mat", write_mat73, "acc", "tacho", "dataset 'fs'"),
    "hdf5": ("rec.h5", write_hdf5, "run1/acc", "tacho", "attribute 'sample_rate'"),
    "wav_2ch": ("rec.wav", write_wav, 0, 1, "the WAV header"),
    "tdms": ("rec.tdms", write_tdms, "rig/acc", "tacho", "wf_increment of rig/acc"),
    "uff58": ("rec.uff", write_uff, "acc", "tacho", "the abscissa increment of 'acc'"),
}


def check_orders(res, orders=DEFAULT_ORDERS, tol_rel=0.005):
    o, a = np.asarray(res.orders), np.asarray(res.amplitude)
    for o_true, amp in orders:
        sel = np.flatnonzero(np.abs(o - o_true) <= 0.2)
        k = sel[np.argmax(a[sel])]
        assert abs(o[k] - o_true) <= 0.5 * res.resolution_orders + 1e-9, (o_true, o[k])
        assert a[k] == pytest.approx(amp * RMS, rel=tol_rel), o_true


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_every_format_gives_the_orders(tmp_path, fmt):
    name, write, col, tcol, fs_source = FORMATS[fmt]
    t, acc, tacho, _ = record()
    path = tmp_path / name
    write(path, t, acc, tacho)
    sf = read_signal_file(str(path))
    sig = signal_channel(sf, col)  # no fs given: the file's
    tach = signal_channel(sf, tcol, param="tacho_column")
    assert sig.fs_hz == pytest.approx(FS, rel=1e-9) and sig.fs_source == fs_source
    assert sig.t0_s == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(sig.x, acc, atol=1e-6)  # float32 WAV, 9-digit text
    params = OrderParams(max_order=10, speed=TachoSpeed(tacho_column=tcol))
    shaft = shaft_from_params(params, tacho=tach)
    res = analyse_orders(sig.x, sig.fs_hz, shaft, params, t0_s=sig.t0_s).result
    check_orders(res)


def test_named_columns_by_index_too(tmp_path):
    t, acc, tacho, _ = record()
    write_text(tmp_path / "rec.csv", t, acc, tacho)
    sf = read_signal_file(str(tmp_path / "rec.csv"))
    assert sf.names == ["t", "acc", "tacho"]
    assert [column_index(sf, c) for c in (1, "1", "acc", "ACC", "tacho")] == [1, 1, 1, 1, 2]
    # left out: the first column that is not time (nor the tacho)
    assert signal_channel(sf).name == "acc"
    assert signal_channel(sf, exclude=(1,)).name == "tacho"


def test_time_column_gives_fs_and_the_clock(tmp_path):
    """Times from 2 s on: the signal's clock starts there, and an rpm profile on that clock lines up."""
    t, acc, tacho, prof = record(t0_s=2.0)
    write_text(tmp_path / "rec.csv", t, acc, tacho, time_name="time_s")
    sig = signal_channel(read_signal_file(str(tmp_path / "rec.csv")), "acc")
    assert sig.time_column == "time_s" and sig.t0_s == pytest.approx(2.0, abs=1e-9)
    assert sig.fs_hz == pytest.approx(FS, rel=1e-9)
    tk = np.linspace(0, DURATION_S, 101)
    params = OrderParams(max_order=10, speed={"t_s": (tk + 2.0).tolist(), "rev_per_s": prof.rev_per_s(tk).tolist()})
    res = analyse_orders(sig.x, sig.fs_hz, shaft_from_params(params), params, t0_s=sig.t0_s).result
    assert res.meta["signal_span_s"][0] == pytest.approx(2.0)
    check_orders(res)


def test_time_column_rounded_to_few_digits_still_uniform(tmp_path):
    """Times printed to the microsecond at 51.2 kHz (steps of 19 or 20 us for the true 19.53 us:
    one rounded step would give fs 2.4 % off); the least-squares step gives it to 1e-6."""
    n, fs = 20000, 51200.0
    t = np.round(np.arange(n) / fs, 6)
    np.savetxt(tmp_path / "r.csv", np.c_[t, np.sin(np.arange(n))], delimiter=",", header="t,x", comments="",
               fmt="%.6f")
    assert set(np.round(np.diff(t) * 1e6).astype(int)) == {19, 20}
    sig = signal_channel(read_signal_file(str(tmp_path / "r.csv")))
    assert sig.fs_hz == pytest.approx(fs, rel=1e-6)


def test_time_column_is_never_the_signal(tmp_path):
    t, acc, tacho, _ = record()
    write_text(tmp_path / "rec.csv", t, acc, tacho)
    sf = read_signal_file(str(tmp_path / "rec.csv"))
    for spec in ("t", 0, "0"):
        with pytest.raises(BadParameter, match=r"column 0 't' of .* is its time column .* choose a signal column: "
                                               r"1 'acc', 2 'tacho'") as ei:
            signal_channel(sf, spec)
        assert ei.value.param == "column"
    with pytest.raises(BadParameter, match="is its time column") as ei:
        signal_channel(sf, "t", param="tacho_column")
    assert ei.value.param == "tacho_column"
    # a headerless file has no time column unless told: there --time-column names it
    np.savetxt(tmp_path / "plain.csv", np.c_[t, acc], delimiter=",")
    plain = read_signal_file(str(tmp_path / "plain.csv"))
    with pytest.raises(MissingParameter, match="no sample rate"):
        signal_channel(plain, 1)
    assert signal_channel(plain, 1, time_column=0).fs_hz == pytest.approx(FS, rel=1e-9)
    with pytest.raises(BadParameter, match="is its time column"):
        signal_channel(plain, 0, time_column=0)


@pytest.mark.parametrize("case, needle", [
    ("gap", r"time column 0 't' is not uniform: it steps 0.0005 s from line 1002 to the next row, its median "
            r"step is 0.000125 s"),
    ("drift", r"time column 0 't' is not uniform: at line \d+ it is [+-]\d+\.\d\d samples off the uniform grid"),
    ("repeat", r"time column 0 't' is not uniform: it steps 0 s from line 501"),
])
def test_non_uniform_time_column_rejected(tmp_path, case, needle):
    n = 4000
    t = np.arange(n) / FS
    if case == "gap":
        t[1001:] += 3 / FS  # three samples dropped after line 1002 (header on line 1)
    elif case == "drift":
        t = t * (1 + 0.02 * np.arange(n) / n)  # the rate changes by 2 % over the record
    else:
        t[500] = t[499]
    np.savetxt(tmp_path / "r.csv", np.c_[t, np.ones(n)], delimiter=",", header="t,x", comments="", fmt="%.9g")
    with pytest.raises(InputError, match=needle):
        signal_channel(read_signal_file(str(tmp_path / "r.csv")))


def test_fs_must_agree_with_the_file(tmp_path):
    t, acc, tacho, _ = record()
    write_text(tmp_path / "rec.csv", t, acc, tacho)
    sf = read_signal_file(str(tmp_path / "rec.csv"))
    assert signal_channel(sf, "acc", fs_hz=FS).fs_hz == pytest.approx(FS)
    with pytest.raises(BadParameter, match=r"fs 4000 contradicts time column 't' \(8000 Hz\)") as ei:
        signal_channel(sf, "acc", fs_hz=4000.0)
    assert ei.value.param == "fs"


# --- robust text tables -----------------------------------------------------------------------


def test_decimal_comma_trailing_delimiter_quotes(tmp_path):
    p = tmp_path / "de.csv"
    p.write_text('# exported by a DAQ\n"Zeit";"acc";"tacho";\n0,0;1,5;2,25;\n0,5;-1,25;3;\n1,0;1e-3;0,5;\n')
    sf = read_signal_file(str(p))
    assert sf.names == ["Zeit", "acc", "tacho"]
    np.testing.assert_array_equal(read_table(str(p)), [[0.0, 1.5, 2.25], [0.5, -1.25, 3.0], [1.0, 1e-3, 0.5]])
    assert signal_channel(sf).fs_hz == pytest.approx(2.0)  # "Zeit" is time: steps of 0.5 s
    (tmp_path / "ws.txt").write_text("t acc\n0 1,5\n1 2,5\n")
    np.testing.assert_array_equal(read_table(str(tmp_path / "ws.txt")), [[0, 1.5], [1, 2.5]])


@pytest.mark.parametrize("text, needle", [
    ("t;x\n0;1\n1;2\n2\n",
     r"line 4: 1 field\(s\), the table has 2: a short row \(the last row: is the file cut off\?\)"),
    ("t;x\n0;1\n1\n2;3\n", r"line 3: 1 field\(s\), the table has 2: a short row\)"),
    ("t;x\n0;1\n1;2;3\n", r"line 3: 3 field\(s\), the table has 2: a long row"),
    ("t;x\n0;1\n1;abc\n", r"line 3, column 1 \('x'\): 'abc' is not a number"),
    ("1,2\n3,x\n", r"line 2, column 1: 'x' is not a number"),
])
def test_bad_rows_name_their_line(tmp_path, text, needle):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(InputError, match="not a numeric table") as ei:
        read_signal_file(str(p))
    assert ei.value.__class__ is InputError
    assert re.search(needle, str(ei.value)), str(ei.value)


def test_empty_cell_in_a_signal_names_its_line(tmp_path):
    p = tmp_path / "hole.csv"
    p.write_text("t,acc\n" + "".join(f"{i / 100},{'' if i == 7 else i}\n" for i in range(20)))
    with pytest.raises(InputError, match=r"column 1 'acc' is empty or NaN at line 9"):
        signal_channel(read_signal_file(str(p)), "acc")


def test_unknown_and_ambiguous_names(tmp_path):
    t, acc, tacho, _ = record()
    write_text(tmp_path / "rec.csv", t[:100], acc[:100], tacho[:100])
    sf = read_signal_file(str(tmp_path / "rec.csv"))
    with pytest.raises(BadParameter, match=r"column 'ay': .* has no column of that name \(its columns: 0 't', "
                                           r"1 'acc', 2 'tacho'\)") as ei:
        column_index(sf, "ay")
    assert ei.value.param == "column"
    with pytest.raises(BadParameter, match=r"tacho column 5: .* has 3 column\(s\)"):
        column_index(sf, 5, "tacho_column")
    np.savetxt(tmp_path / "plain.csv", np.c_[acc[:100], tacho[:100]], delimiter=",")
    with pytest.raises(BadParameter, match="has no column names"):
        column_index(read_signal_file(str(tmp_path / "plain.csv")), "acc")
    h5py = pytest.importorskip("h5py")
    with h5py.File(tmp_path / "two.h5", "w") as f:
        f["a/acc"] = acc[:100]
        f["b/acc"] = acc[:100]
    two = read_signal_file(str(tmp_path / "two.h5"))
    with pytest.raises(BadParameter, match="has 2 columns of that name"):
        column_index(two, "acc")
    assert two.names[column_index(two, "b/acc")] == "b/acc"


def test_a_missing_reader_names_the_extra(tmp_path, monkeypatch):
    import sys

    (tmp_path / "x.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)
    (tmp_path / "x.tdms").write_bytes(b"TDSm" + b"\0" * 100)
    (tmp_path / "x.uff").write_text("    -1\n    58\n")
    for module, name in (("h5py", "x.h5"), ("nptdms", "x.tdms"), ("pyuff", "x.uff")):
        monkeypatch.setitem(sys.modules, module, None)  # import fails as if not installed
        with pytest.raises(InputError, match=r"needs the Python package .* not installed: "
                                             r"pip install 'ordertrack\[formats\]'"):
            read_signal_file(str(tmp_path / name))


def test_unreadable_binary_files_are_input_errors(tmp_path):
    for name in ("x.mat", "x.h5", "x.tdms", "x.uff", "x.wav"):
        (tmp_path / name).write_bytes(b"this is not that format\n" * 4)
        with pytest.raises(InputError, match=rf"{name}: "):
            read_signal_file(str(tmp_path / name))


# --- speed inputs ----------------------------------------------------------------------------


@pytest.mark.parametrize("header, scale", [
    ("t_s,rpm", 60.0), ("time,rev_per_s", 1.0), ("t,rps", 1.0), ("Time [s],Speed [Hz]", 1.0),
    ("t;speed [rpm]", 60.0), ("t_ms,speed_rev_per_s", 1.0), (None, 60.0),
])
def test_rpm_profile_unit_by_column_name(tmp_path, header, scale):
    prof = profile("runup", DURATION_S)
    tk = np.linspace(0, DURATION_S, 51)
    delim = ";" if header and ";" in header else ","
    t_col = tk * (1e3 if header and header.startswith("t_ms") else 1.0)
    np.savetxt(tmp_path / "p.csv", np.c_[t_col, scale * prof.rev_per_s(tk)], delimiter=delim, fmt="%.10g",
               header=header or "", comments="")
    p = read_speed_profile(str(tmp_path / "p.csv"))
    np.testing.assert_allclose(p.t_s, tk, atol=1e-12)
    np.testing.assert_allclose(p.rev_per_s, prof.rev_per_s(tk), rtol=1e-9)
    assert p.unit == ("rpm" if scale == 60 else "rev_per_s")


def test_rpm_profile_picks_the_speed_column_by_name(tmp_path):
    tk = np.linspace(0, 1, 11)
    np.savetxt(tmp_path / "p.csv", np.c_[tk, 5 + tk, 300 + 60 * tk], delimiter=",", header="t,torque_nm,rpm",
               comments="")
    p = read_speed_profile(str(tmp_path / "p.csv"))
    assert p.column == "rpm" and p.rev_per_s[0] == pytest.approx(5.0)
    assert read_speed_profile(*split_file_column(f"{tmp_path / 'p.csv'}:2")).rev_per_s[-1] == pytest.approx(6.0)
    np.savetxt(tmp_path / "q.csv", np.c_[tk, tk, tk], delimiter=",", header="t,a,b", comments="")
    with pytest.raises(BadParameter, match="which column is the speed") as ei:
        read_speed_profile(str(tmp_path / "q.csv"))
    assert ei.value.param == "rpm_column"


def test_pulse_times_column_shorter_than_the_others(tmp_path):
    """A wind-turbine style table: signal rows and, in one column, the tacho event times (fewer,
    so its cells are empty after the last). The shaft from those times gives the orders."""
    t, acc, tacho, prof = record()
    _, t_rise = render_tacho(prof, FS, pulses_per_rev=1, seed=5)
    col = np.full(t.size, np.nan)
    col[: t_rise.size] = t_rise
    lines = ["t,acc,tacho_times_s"] + [f"{a:.9g},{b:.9g}," + ("" if c != c else f"{c:.12g}")
                                       for a, b, c in zip(t, acc, col)]
    (tmp_path / "wt.csv").write_text("\n".join(lines) + "\n")
    tp, label = read_pulse_times(str(tmp_path / "wt.csv"), "tacho_times_s")
    assert label == "tacho_times_s"
    np.testing.assert_allclose(tp, t_rise, atol=1e-9)
    sig = signal_channel(read_signal_file(str(tmp_path / "wt.csv")), "acc")
    params = OrderParams(max_order=10, speed={"pulse_times_s": tp.tolist()})
    shaft = shaft_from_params(params)
    assert shaft.source == "tacho" and shaft.info["input"] == "pulse times"
    check_orders(analyse_orders(sig.x, sig.fs_hz, shaft, params).result)


def test_pulse_times_bad_inputs(tmp_path):
    (tmp_path / "p.csv").write_text("pulse_s\n0.1\n0.2\n\n0.15\n0.4\n")
    with pytest.raises(InputError, match=r"pulse times are not strictly increasing at line 5 \(0.2 s then 0.15 s\)"):
        read_pulse_times(str(tmp_path / "p.csv"))
    (tmp_path / "h.csv").write_text("a,pulse_s\n1,0.1\n2,\n3,0.3\n4,\n")
    with pytest.raises(InputError, match=r"empty or NaN at line 3, before its last time"):
        read_pulse_times(str(tmp_path / "h.csv"), "pulse_s")
    with pytest.raises(BadParameter, match="say which holds the pulse times") as ei:
        read_pulse_times(str(tmp_path / "h.csv"))
    assert ei.value.param == "pulse_times"
    (tmp_path / "ms.csv").write_text("pulse_ms\n100\n200\n300\n")
    np.testing.assert_allclose(read_pulse_times(str(tmp_path / "ms.csv"))[0], [0.1, 0.2, 0.3])


def wheel_60_2(prof, missing=(58, 59), ppr=60):
    """True pulse times of a 60-tooth wheel with teeth 58 and 59 of every revolution removed."""
    _, tk = render_tacho(prof, 51200.0, pulses_per_rev=ppr)  # every tooth; times are exact
    k = np.arange(tk.size)
    return tk[~np.isin(k % ppr, missing)]


#: order -> (peak amplitude, cosine phase deg at true angle 0)
PHASED = {1.0: (1.0, 30.0), 4.0: (0.4, -100.0)}


def phased_signal(prof, fs):
    t = np.arange(int(fs * prof.duration_s)) / fs
    th = prof.angle_rev(t)
    return sum(a * np.cos(2 * np.pi * o * th + np.radians(ph)) for o, (a, ph) in PHASED.items()) \
        + 0.005 * np.random.default_rng(7).standard_normal(t.size)


def check_phased(res, theta0_rev):
    """Amplitude and phase of PHASED, the phase referred to angle 0 at true angle ``theta0_rev``."""
    o = np.asarray(res.orders)
    for order, (a, ph) in PHASED.items():
        k = int(np.argmin(np.abs(o - order)))
        assert res.amplitude[k] == pytest.approx(a, rel=0.003), order
        want = ph + 360.0 * order * theta0_rev
        assert abs((res.phase_deg[k] - want + 180.0) % 360.0 - 180.0) <= 0.5, (order, res.phase_deg[k], want)


def test_missing_teeth_60_2_pulse_times():
    """A 60-2 wheel: the gap is found in every revolution and its first tooth after is angle 0
    (true angle (60 j + 0.25) / 60 rev, render_tacho's tooth k at (k + 0.25) / 60)."""
    prof = Profile("linear", 4.0, 5.0, 15.0)
    tp = wheel_60_2(prof)
    shaft = shaft_from_pulses(tp, 60, missing_teeth=2)
    info = shaft.info
    revs = prof.angle_rev(4.0)
    assert info["missing_teeth"] == 2 and info["n_missed"] == 0 and abs(info["gaps"] - revs) <= 1
    assert info["revolutions_without_gap"] == 0
    # the first gap is after tooth 57 of revolution 0, so angle 0 is tooth 60: true angle 1 + 0.25 / 60
    theta0 = 1.0 + 0.25 / 60
    t_grid = np.linspace(0.0, prof.duration_s, 400001)
    assert info["first_gap_s"] == pytest.approx(float(np.interp(theta0, prof.angle_rev(t_grid), t_grid)), abs=1e-6)
    fs = 4000.0
    res = analyse_orders(phased_signal(prof, fs), fs, shaft, OrderParams(max_order=10, amplitude="peak")).result
    assert "missing-teeth gap" in res.meta["phase_reference"]
    check_phased(res, theta0)
    t, v = speed_samples(shaft)
    np.testing.assert_allclose(v, prof.rev_per_s(t), rtol=2e-3)


def test_missing_teeth_unstated_still_right_and_hinted():
    prof = Profile("linear", 4.0, 5.0, 15.0)
    shaft = shaft_from_pulses(wheel_60_2(prof), 60)
    assert "missing_teeth 2 and pulses_per_rev 60" in shaft.info["note"]
    fs = 4000.0
    res = analyse_orders(phased_signal(prof, fs), fs, shaft, OrderParams(max_order=10, amplitude="peak")).result
    o = np.asarray(res.orders)
    for order, (a, _) in PHASED.items():
        assert res.amplitude[int(np.argmin(np.abs(o - order)))] == pytest.approx(a, rel=0.003)


def test_missing_teeth_tacho_signal():
    """The same wheel as a sampled tacho signal (the tacho column route)."""
    prof = Profile("linear", 4.0, 5.0, 15.0)
    fs = 51200.0
    k = np.arange(int(60 * prof.angle_rev(4.0)) + 1)
    tacho, t_rise = render_tacho(prof, fs, pulses_per_rev=60, drop=tuple(k[np.isin(k % 60, (58, 59))]))
    shaft = shaft_from_tacho(tacho, fs, 60, missing_teeth=2)
    assert shaft.info["n_missed"] == 0 and shaft.info["gaps"] >= 39
    x = phased_signal(prof, fs)
    res = analyse_orders(x, fs, shaft, OrderParams(max_order=10, amplitude="peak")).result
    assert prof.angle_rev(t_rise[0]) == pytest.approx(0.25 / 60, abs=1e-6)  # tooth 0 is the first pulse
    check_phased(res, 1.0 + 0.25 / 60)  # angle 0: tooth 60, the first after the first gap


@pytest.mark.parametrize("ppr, missing, needle", [
    (50, 2, "two gaps are 60 tooth pitches apart, not a multiple of pulses_per_rev 50"),
    (60, 3, "no gap of 4 tooth pitches"),
    (4, 2, "needs 0, or at most pulses_per_rev - 3"),
])
def test_missing_teeth_wrong_wheel(ppr, missing, needle):
    tp = wheel_60_2(Profile("linear", 2.0, 5.0, 10.0))
    with pytest.raises(BadParameter, match=needle) as ei:
        shaft_from_pulses(tp, ppr, missing_teeth=missing)
    assert ei.value.param == "missing_teeth"


def test_speed_samples_follow_the_true_speed():
    t, acc, tacho, prof = record()
    shaft = shaft_from_tacho(tacho, FS, 1)
    ts, v = speed_samples(shaft)
    assert ts.size > 100 and ts[0] >= shaft.t_start_s and ts[-1] <= shaft.t_end_s
    np.testing.assert_allclose(v, prof.rev_per_s(ts), rtol=3e-3)

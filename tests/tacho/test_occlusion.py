"""Something fixed in front of the rotor (a fan guard's wires): the rotor is seen through it, not beside it.

:func:`engine.tacho.evidence.occluded_samples` must find the annulus' samples that hardly change
while the pattern behind them turns, in thin runs along a ring, and nothing where the pattern
simply did not sweep a wide part of the ring, or where nothing turns at all;
:func:`engine.tacho.evidence.fill_occluded` must fill them from around them. The truth here is
the mask put in; on rendered clips (tests/tacho/test_polar.py), the rendered speed.
"""

import numpy as np

from engine.tacho.evidence import OCCLUDED_RUN, fill_occluded, occluded_samples

N_BINS = 720


def _turning(n=120, n_rows=6, deg_per_frame=7.0, n_blades=5, seed=0):
    """Polar images (0..1) of a blade pattern turning ``deg_per_frame``, with a little noise."""
    rng = np.random.default_rng(seed)
    phi = 2 * np.pi * np.arange(N_BINS) / N_BINS
    a = np.radians(deg_per_frame) * np.arange(n)[:, None, None]
    radial = np.linspace(0.8, 1.2, n_rows)[None, :, None]
    blades = 0.4 + 0.2 * np.tanh(4 * np.sin(n_blades * (phi[None, None, :] - a))) * radial
    return (blades + rng.normal(0, 0.004, (n, n_rows, N_BINS))).astype(np.float32)


def _wires(n_wires=23, width_bins=5, offset=3):
    mask = np.zeros(N_BINS, bool)
    for k in range(n_wires):
        at = offset + int(round(k * N_BINS / n_wires))
        mask[np.arange(at, at + width_bins) % N_BINS] = True
    return mask


def test_the_wires_in_front_of_a_turning_rotor_are_found():
    stack = _turning()
    wires = _wires()
    stack[:, :, wires] = 0.75  # (the wires' grey: they hide the rotor)
    found = occluded_samples(stack)
    assert found is not None and found.shape == stack.shape[1:]
    for row in found:
        # every wire bin, and at most one bin more each side of a wire (its edges, widened)
        assert row[wires].all()
        widened = wires | np.roll(wires, 1) | np.roll(wires, -1)
        assert not (row & ~widened).any()


def test_the_wires_are_found_under_a_changing_light():
    # faint blades (contrast 0.04) and a light drifting by 7 %: the wires then change with the light as much as
    # the rotor changes behind them; with each frame's light taken out they do not change at all
    stack = 0.5 + 0.2 * (_turning() - 0.4)
    wires = _wires(n_wires=49, width_bins=3)
    stack[:, :, wires] = 0.7
    gain = 1.0 + 0.07 * np.sin(np.linspace(0, 3 * np.pi, stack.shape[0]))[:, None, None]
    lit = (stack * gain).astype(np.float32)
    assert np.median(lit[:, :, wires].std(axis=0)) > 0.5 * np.median(lit[:, :, ~wires].std(axis=0))
    found = occluded_samples(lit)
    assert found is not None and found[:, wires].all()


def test_a_wire_across_the_circles_start_is_one_run():
    stack = _turning()
    wire = np.zeros(N_BINS, bool)
    wire[[N_BINS - 2, N_BINS - 1, 0, 1, 2]] = True  # (wraps around bin 0)
    stack[:, :, wire] = 0.2
    found = occluded_samples(stack)
    assert found is not None and found[:, wire].all()


def test_nothing_is_found_on_a_rotor_seen_whole():
    assert occluded_samples(_turning()) is None
    # nor where nothing turns (a rotor at rest: every sample hardly changes, none less than the others)
    still = _turning(deg_per_frame=0.0)
    assert occluded_samples(still) is None


def test_a_part_of_the_ring_the_pattern_did_not_sweep_is_not_taken_for_a_wire():
    # a single slow blade (1-fold, 0.1 deg per frame for 120 frames): most of the ring sees no change at all,
    # in runs far wider than a wire
    stack = _turning(deg_per_frame=0.1, n_blades=1)
    found = occluded_samples(stack)
    assert found is None or found.sum(axis=1).max() <= 2 * (OCCLUDED_RUN * N_BINS + 2)


def test_filled_samples_are_the_line_between_their_neighbours():
    rng = np.random.default_rng(3)
    stack = rng.uniform(0, 1, (4, 3, N_BINS)).astype(np.float32)
    mask = np.zeros((3, N_BINS), bool)
    mask[1, 10:14] = True
    mask[2, [N_BINS - 1, 0]] = True  # (across the circle's start)
    want = stack.copy()
    for j in range(4):
        for i in range(10, 14):
            w = (i - 9) / 5.0
            want[j, 1, i] = stack[j, 1, 9] * (1 - w) + stack[j, 1, 14] * w
        want[j, 2, N_BINS - 1] = stack[j, 2, N_BINS - 2] * 2 / 3 + stack[j, 2, 1] / 3
        want[j, 2, 0] = stack[j, 2, N_BINS - 2] / 3 + stack[j, 2, 1] * 2 / 3
    fill_occluded(stack, mask)
    np.testing.assert_allclose(stack, want, rtol=1e-5, atol=1e-6)
    # filling again changes nothing (a block's leading frame was filled with the block before)
    again = stack.copy()
    fill_occluded(again, mask)
    np.testing.assert_array_equal(again, stack)

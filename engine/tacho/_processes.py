"""The multiprocessing context the engine's worker processes start from."""

from __future__ import annotations

import multiprocessing as mp


def pool_context():
    """A ``forkserver`` context whose server preloads the engine (:mod:`engine.tacho._preload`), else ``spawn``.

    With ``spawn`` each worker imported numpy, OpenCV, SciPy and the engine and
    loaded the compiled kernels itself, about a CPU second per worker on every
    run, while the parent was busy placing the ROI on the same cores. The fork
    server does that once per process and forks each worker from there
    (single-threaded, so the fork is safe, unlike forking this process and its
    decoding threads). Where there is no fork server (Windows), ``spawn``.
    """
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    # (one server per process: what the first pool sets is its preload; every caller wants the same)
    ctx.set_forkserver_preload(["engine.tacho._preload"])
    return ctx

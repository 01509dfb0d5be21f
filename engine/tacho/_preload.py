"""What the engine's fork server loads once, before it forks any worker (see :mod:`engine.tacho._processes`).

The modules a hex chunk needs, and the compiled kernels:
each worker forked from the server starts with them loaded instead of
importing them again (about a CPU second a worker with ``spawn``).
"""

from . import chunks  # noqa: F401  (imported for the side effect: loaded before the fork)
from .kernels import warm

warm()

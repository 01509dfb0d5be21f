"""``python -m service.cli``: the ``ordertrack`` command."""

from .main import main

raise SystemExit(main())

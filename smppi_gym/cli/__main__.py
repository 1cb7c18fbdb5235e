"""``python -m smppi_gym.cli``: the ``smppi-gym`` command."""

from smppi_gym.cli import main

raise SystemExit(main())

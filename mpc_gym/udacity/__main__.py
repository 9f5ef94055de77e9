"""``python -m mpc_gym.udacity serve|connect`` (see :mod:`mpc_gym.udacity.cli`)."""

from .cli import main

raise SystemExit(main())

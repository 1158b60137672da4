"""``python -m rl_hil.cli``: the ``rl-hil`` command."""

import sys

from rl_hil.cli import main

sys.exit(main())

"""``python -m xgo_gym``: the same as the ``xgo-gym`` command."""

import sys

from xgo_gym.cli import main

sys.exit(main())

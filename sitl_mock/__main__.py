"""``python -m sitl_mock``: the same as ``ibsmc-sim``."""

import sys

from .cli import main

sys.exit(main())

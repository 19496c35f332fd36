"""``python -m vmr_bench [--quick ...]``: the same as ``vmr bench``."""

import sys

from .driver import main

sys.exit(main())

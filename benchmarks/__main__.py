"""``python -m benchmarks [--quick ...]``: the same as ``vmr bench``."""

import sys

from .driver import main

sys.exit(main())

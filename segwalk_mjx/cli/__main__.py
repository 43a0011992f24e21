"""``python -m segwalk_mjx.cli``: the same entry point as the ``segwalk`` console script."""

import sys

from segwalk_mjx.cli import main

sys.exit(main())

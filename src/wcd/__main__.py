"""``python -m wcd``: the `wcd` command."""

import sys

from wcd.cli import main

sys.exit(main())

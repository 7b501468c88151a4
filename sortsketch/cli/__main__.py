"""``python -m sortsketch.cli``: the console script without its installed wrapper."""

import sys

from sortsketch.cli import main

sys.exit(main())

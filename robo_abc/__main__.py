"""``python -m robo_abc`` is ``robo-abc``."""

import sys

from robo_abc.cli import main

sys.exit(main())

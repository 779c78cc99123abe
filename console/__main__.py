"""``python -m console`` is ``usv-console``."""

import sys

from console.cli import main

sys.exit(main())

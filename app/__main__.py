"""``python -m app`` is the ``venibot`` command."""

import sys

from app.cli import main

sys.exit(main())

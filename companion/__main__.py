"""``python -m companion``: same as ``beacon-companion``."""

import sys

from companion.commands.cli import main

sys.exit(main())

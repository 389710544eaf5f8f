"""``python -m companion``: same as ``beacon-companion``."""

import sys

from companion.cli import main

sys.exit(main())

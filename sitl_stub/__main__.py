"""``python -m sitl_stub``: same as ``sitl-stub``."""

import sys

from sitl_stub.cli import main

sys.exit(main())

"""``python -m ehydraulic_control.tools.cli``."""

import sys

from ehydraulic_control.tools.cli import main

sys.exit(main())

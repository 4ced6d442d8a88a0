"""``python -m hisrig``."""

import sys

from hisrig.cli import main

sys.exit(main())

"""``python -m hisrig.cli``."""

import sys

from hisrig.cli import main

sys.exit(main())

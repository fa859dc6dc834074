"""``python -m bench.report`` (make report)."""

import sys

from . import main

sys.exit(main())

"""``python -m server``: the render server (same as ``permweb render-server``)."""

import sys

from .cli import main

sys.exit(main())

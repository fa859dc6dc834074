"""``python -m server``: the render server (same as ``permweb render-server``)."""

import sys

from .render_server import main

sys.exit(main())

"""``python -m ltmvo.export``: see :mod:`ltmvo.export.cli`."""

import sys

from ltmvo.export.cli import main

sys.exit(main())

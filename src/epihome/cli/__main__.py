"""``python -m epihome.cli``: the same as the ``epihome`` script."""

import sys

from epihome.cli import main

sys.exit(main())

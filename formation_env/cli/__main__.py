"""``python -m formation_env.cli``: the ``formation`` command."""

import sys

from .app import main

sys.exit(main())

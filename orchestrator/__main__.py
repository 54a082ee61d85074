"""``python -m orchestrator`` is ``orchestrate``."""

import sys

from .cli import main

sys.exit(main())

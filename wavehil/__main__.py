"""``python -m wavehil …`` is the ``wavehil`` command."""

import sys

from wavehil.app.cli import main

sys.exit(main())

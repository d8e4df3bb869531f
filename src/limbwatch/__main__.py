"""``python -m limbwatch``: the ``limbwatch`` command."""

import sys

from limbwatch.workflow.cli import main

sys.exit(main())

"""`python -m nudge.cli ...` runs the `nudge` command line."""

import sys

from nudge.cli import main

sys.exit(main())

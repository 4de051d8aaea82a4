"""``python -m mrba_tune`` runs the command line."""

import sys

from mrba_tune.cli import main

sys.exit(main())

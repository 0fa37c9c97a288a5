"""``python -m certify`` runs the command line."""

import sys

from certify.cli import main

if __name__ == "__main__":  # not when a spawned worker process imports the main module
    sys.exit(main())

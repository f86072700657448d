"""``python -m harness.cli``: the ``scmil`` command, kept at its old place (harness.commands)."""

import sys

from harness.commands.cli import main

if __name__ == "__main__":
    sys.exit(main())

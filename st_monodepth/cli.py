"""What every command line of the project (``tools/``, ``experiments/``) shares."""
from __future__ import annotations

import os
import sys

from .errors import STError

# Errors a user can fix from the message alone (a bad path, config key or value).
USER_ERRORS = (STError, ValueError, FileNotFoundError, FileExistsError, NotADirectoryError, KeyError,
               RuntimeError)


def run_main(main) -> None:
    """Run ``main()`` and exit with its code; expected errors become one line on stderr and
    exit code 2, an interrupt exit code 130 (``ST_DEBUG=1`` shows the traceback)."""
    try:
        sys.exit(main() or 0)
    except KeyboardInterrupt as e:
        if str(e):
            print(f"interrupted: {e}", file=sys.stderr)
        sys.exit(130)
    except USER_ERRORS as e:
        if os.environ.get("ST_DEBUG"):
            raise
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)

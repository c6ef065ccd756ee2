"""``python -m kestrel_codegen``: the ``kestrel-codegen`` command."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())

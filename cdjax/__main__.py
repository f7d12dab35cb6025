"""``python -m cdjax …``: the ``cdjax`` command line (:func:`cdjax.cli.main`), for
environments where the console script is not on the path."""

import sys

from cdjax.cli import main

sys.exit(main())

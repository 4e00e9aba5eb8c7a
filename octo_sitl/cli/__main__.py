"""`python -m octo_sitl.cli` = the `octo-sitl` console script."""

import sys

from octo_sitl.cli import main

sys.exit(main())

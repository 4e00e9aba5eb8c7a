"""`python -m octo_sitl.cli` = the `octo-sitl` console script."""

from octo_sitl.cli import run

run()

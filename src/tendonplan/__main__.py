"""`python -m tendonplan` runs the command line."""

from tendonplan.cli import run

run()

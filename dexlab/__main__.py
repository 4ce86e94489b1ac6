"""`python -m dexlab` is the `dexlab` command."""

from dexlab.cli import main

main()

"""`python -m stlsynth.cli`."""

from . import main

main()

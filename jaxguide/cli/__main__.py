"""python -m jaxguide.cli: the same entry point as the jaxguide command."""
import sys

from jaxguide.cli import main

sys.exit(main())

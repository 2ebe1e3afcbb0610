"""`python -m jaxqpso`: the same as the `jaxqpso` console script."""

import sys

from jaxqpso.cli import main

if __name__ == "__main__":
    sys.exit(main())

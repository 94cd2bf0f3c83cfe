"""`python -m pivot_r.parse`: measure a primitive parser's accuracy (data/results/parsing.json).

The code is `pivot_r.experiments.parsing`."""
import sys

from pivot_r.experiments.parsing import main

if __name__ == "__main__":
    sys.exit(main())

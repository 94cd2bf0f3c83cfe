"""`python -m pivot_r.train`: train a policy (PIVOT-R or a baseline) on a dataset.

The code is `pivot_r.training.train`."""
import sys

from pivot_r.training.train import main

if __name__ == "__main__":
    sys.exit(main())

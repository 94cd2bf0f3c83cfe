"""`python -m pivot_r.collect`: collect expert demonstrations into a checksummed HDF5 dataset.

The code is `pivot_r.dataset.collect`."""
import sys

from pivot_r.dataset.collect import main

if __name__ == "__main__":
    sys.exit(main())

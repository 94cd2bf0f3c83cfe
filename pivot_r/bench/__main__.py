from __future__ import annotations

import sys

from pivot_r.core.outputs import ArgumentParser

BENCHES = {"sim": "pivot_r.bench.sim", "model": "pivot_r.bench.model", "ahe": "pivot_r.bench.ahe"}


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m pivot_r.bench")
    p.add_argument("name", choices=sorted(BENCHES))
    args, rest = p.parse_known_args(argv)
    module = __import__(BENCHES[args.name], fromlist=["main"])
    return module.main(rest)


if __name__ == "__main__":
    sys.exit(main())

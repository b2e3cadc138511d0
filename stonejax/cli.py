"""The ``stonejax`` command line: ``stonejax demo``."""
from __future__ import annotations

import argparse
import sys


def main(argv=None):
    parser = argparse.ArgumentParser(prog="stonejax", description="stones moving in rivers, in JAX")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="lid-driven cavity at Re 100 against Ghia et al. (1982)")
    demo.add_argument("--out", default="stonejax-demo", help="output folder (default: stonejax-demo)")
    demo.add_argument("--n", type=int, default=48, help="cells across the cavity (default 48)")
    args = parser.parse_args(argv)
    if args.command == "demo":
        if args.n < 8:
            parser.error(f"--n {args.n}: must be >= 8")
        from .demo import run_demo
        run_demo(args.out, n=args.n)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""`python -m service`: the same as `cuae serve` (flags and CUAE_* environment variables)."""

import sys

from cuae_cli.main import main

if __name__ == "__main__":
    sys.exit(main(["serve", *sys.argv[1:]]))

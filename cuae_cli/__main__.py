"""`python -m cuae_cli ARGS`: the same as `cuae ARGS` (the server process is `python -m cuae_cli serve ...`)."""

import sys

from cuae_cli.main import main

if __name__ == "__main__":
    sys.exit(main())

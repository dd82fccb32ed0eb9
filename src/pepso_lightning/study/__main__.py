"""`python -m pepso_lightning.study` = `pepso study` (same messages and exit codes)."""

import sys

from pepso_lightning.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["study", *sys.argv[1:]]))

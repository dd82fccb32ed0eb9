"""`python -m pepso_lightning.study` = `pepso study`."""

from pepso_lightning.study.cli import main

if __name__ == "__main__":
    raise SystemExit(main())

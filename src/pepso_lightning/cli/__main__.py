"""``python -m pepso_lightning.cli <command> ...`` = ``pepso <command> ...`` (the study's printed
commands use it, so that they run where the console script is not on ``PATH``)."""

if __name__ == "__main__":
    from pepso_lightning.cli import main

    raise SystemExit(main())

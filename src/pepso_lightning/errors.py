"""The error that means "bad input, not a bug": the console script prints its message as one line
(``pepso <command>: error: ...``) and exits with status 2, as for a dataset that fails its checks
(:class:`~pepso_lightning.data.formats.DatasetFormatError`)."""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """A file, folder, argument or override that cannot be used; the message names it and says
    what was expected."""

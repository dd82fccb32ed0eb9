"""The error that means "bad input, not a bug": the console script prints its message as one line
(``pepso <command>: error: ...``) and exits with status 2, as for a dataset that fails its checks
(:class:`~pepso_lightning.data.formats.DatasetFormatError`)."""

from __future__ import annotations

__all__ = ["InputError", "download_failure"]


class InputError(ValueError):
    """A file, folder, argument or override that cannot be used; the message names it and says
    what was expected."""


def download_failure(error: BaseException) -> InputError | None:
    """The one-line message for a failed download (the only network access of the project is
    torchvision fetching ``model.weights`` by name), or None if ``error`` is no such failure."""
    import urllib.error

    seen: set[int] = set()
    current: BaseException | None = error
    while current is not None and id(current) not in seen:
        if isinstance(current, urllib.error.URLError):
            reason = getattr(current, "reason", current)
            return InputError(
                f"could not download the model weights ({reason}); without network pass a local file instead: "
                "model.weights=/path/to/weights.pth (--model.weights for pepso fit), a torchvision state dict "
                "or a checkpoint, or null for random initialisation"
            )
        seen.add(id(current))
        current = current.__cause__ or current.__context__
    return None
